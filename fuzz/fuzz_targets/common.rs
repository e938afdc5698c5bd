//! Oracles shared by the targets: what a reader accepts must be usable downstream.
#![allow(dead_code)]

use nalgebra::Isometry3;

/// A transform a reader returned as valid must be finite (a NaN or infinite pose or extrinsic
/// would silently poison every projection).
pub fn assert_finite(what: &str, t: &Isometry3<f64>) {
    assert!(
        t.to_homogeneous().iter().all(|v| v.is_finite()),
        "{what} accepted but not finite: {t:?}"
    );
}

pub fn assert_finite_pinhole(what: &str, k: &commonrep_data::Pinhole) {
    assert!(
        [k.fx, k.fy, k.cx, k.cy].iter().all(|v| v.is_finite()) && k.fx > 0.0 && k.fy > 0.0,
        "{what} accepted but not a finite positive pinhole: {k:?}"
    );
}
