//! The one item of commonrep-model that `train/src/config.rs` uses, copied from
//! `model/src/loss.rs` (keep in step): the fuzz build must not compile Burn.

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EdgeLoss {
    Norm,
    BalancedBce,
}

impl std::str::FromStr for EdgeLoss {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "norm" => Ok(EdgeLoss::Norm),
            "balanced_bce" => Ok(EdgeLoss::BalancedBce),
            _ => Err(format!("edge loss `{s}` is not `norm` or `balanced_bce`")),
        }
    }
}
