//! Training samples: the Double Siamese pair sampler (docs/architecture.md, "Conventions") and the Common Edges
//! sample, both deterministic for a seed. The random generator is our own SplitMix64 so that a
//! seed means the same pairs on every platform and every version of the `rand` ecosystem.

use crate::error::{DataError, Result};
use crate::preprocess::{canny_edges, chebyshev_distance, CannyParams};
use crate::raster::ImageF32;

/// SplitMix64: tiny, fast, and good enough to draw frames.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator whose state starts at `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in `0..n` (n > 0), by rejection so there is no modulo bias.
    pub fn below(&mut self, n: usize) -> usize {
        let n = n as u64;
        let zone = u64::MAX - u64::MAX % n;
        loop {
            let v = self.next_u64();
            if v < zone {
                return (v % n) as usize;
            }
        }
    }

    /// Uniform in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }

    /// Fisher-Yates shuffle.
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i + 1);
            items.swap(i, j);
        }
    }
}

/// A frame of one of several sequences.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FrameId {
    /// Index of the sequence among those sampled.
    pub sequence: usize,
    /// Index of the frame within that sequence.
    pub frame: usize,
}

/// A frame drawn uniformly over all frames of sequences of the given lengths (at least one
/// frame in all).
pub fn uniform_frame(rng: &mut SplitMix64, lengths: &[usize]) -> FrameId {
    let total: usize = lengths.iter().sum();
    let mut k = rng.below(total.max(1));
    for (sequence, &len) in lengths.iter().enumerate() {
        if k < len {
            return FrameId { sequence, frame: k };
        }
        k -= len;
    }
    FrameId {
        sequence: 0,
        frame: 0,
    }
}

/// How frames are drawn over sequences: uniformly over all frames, or with groups of sequences
/// (the splits of a config) given their own share of the draws, so that 112 real frames can
/// take half of every batch beside 10000 synthetic ones (config `share` of `[[data.train]]`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameDraw {
    lengths: Vec<usize>,
    /// Per sequence, the probability of drawing from it or from one before it; `None`: every
    /// frame equally likely (the draw of `uniform_frame`, so configs without shares keep their
    /// random streams).
    cumulative: Option<Vec<f64>>,
}

/// One group of sequences of a `FrameDraw`: its share of the draws (`None`: a part of what the
/// shared groups leave, by frames) and the lengths of its sequences, in order.
#[derive(Debug, Clone, PartialEq)]
pub struct DrawGroup {
    /// The group's share of the draws, in (0, 1].
    pub share: Option<f64>,
    /// Frames per sequence of the group.
    pub lengths: Vec<usize>,
}

/// Below this, a share sum counts as 1 (shares are written as decimals in TOML).
const SHARE_TOLERANCE: f64 = 1e-6;

/// The first problem of a list of splits' shares that no frames can change: a share outside
/// (0, 1] (with its split's index and the reason), or shares that sum past 1 (no index). The
/// config checks this before preparing anything; `FrameDraw::shared` again, with the frames.
pub fn share_problem(shares: &[Option<f64>]) -> Option<(Option<usize>, String)> {
    let mut given = 0.0;
    for (k, share) in shares.iter().enumerate() {
        if let Some(share) = *share {
            if !(share > 0.0 && share <= 1.0) {
                return Some((Some(k), format!("{share} is not in (0, 1]")));
            }
            given += share;
        }
    }
    (given > 1.0 + SHARE_TOLERANCE).then(|| {
        (
            None,
            format!("the splits' shares sum to {given:.3}, more than 1"),
        )
    })
}

impl FrameDraw {
    /// Every frame of every sequence equally likely.
    pub fn uniform(lengths: &[usize]) -> Self {
        FrameDraw {
            lengths: lengths.to_vec(),
            cumulative: None,
        }
    }

    /// The groups' sequences in order, each group drawn with its share (spread over its frames)
    /// and the groups without one sharing the rest by frames; uniform when no group has a
    /// share. An error names the problem when a share is not in (0, 1], a shared group has no
    /// frames, the shares sum past 1, or they leave nothing (or more than nothing, with every
    /// group shared) for the rest.
    pub fn shared(groups: &[DrawGroup]) -> Result<Self> {
        let lengths: Vec<usize> = groups.iter().flat_map(|g| g.lengths.clone()).collect();
        if groups.iter().all(|g| g.share.is_none()) {
            return Ok(Self::uniform(&lengths));
        }
        let bad = |why: String| Err(DataError::Sampler(why));
        let shares: Vec<Option<f64>> = groups.iter().map(|g| g.share).collect();
        match share_problem(&shares) {
            Some((Some(k), why)) => return bad(format!("split {k}: share {why}")),
            Some((None, why)) => return bad(why),
            None => {}
        }
        let frames = |g: &DrawGroup| g.lengths.iter().sum::<usize>();
        if let Some(k) = groups
            .iter()
            .position(|g| g.share.is_some() && frames(g) == 0)
        {
            return bad(format!("split {k} has a share of the draws but no frames"));
        }
        let given: f64 = shares.iter().flatten().sum();
        let rest_frames: usize = groups
            .iter()
            .filter(|g| g.share.is_none())
            .map(frames)
            .sum();
        let rest = 1.0 - given;
        if rest_frames > 0 && rest <= SHARE_TOLERANCE {
            return bad(format!(
                "the splits' shares sum to {given:.3}, which leaves nothing for the splits without one"
            ));
        }
        if rest_frames == 0 && rest.abs() > SHARE_TOLERANCE {
            return bad(format!(
                "the splits' shares sum to {given:.3}; with no other frames to draw they must sum to 1"
            ));
        }
        let mut cumulative = Vec::with_capacity(lengths.len());
        let mut total = 0.0;
        for g in groups {
            let (mass, of) = match g.share {
                Some(share) => (share, frames(g)),
                None => (rest, rest_frames),
            };
            for &len in &g.lengths {
                total += mass * len as f64 / of.max(1) as f64;
                cumulative.push(total);
            }
        }
        Ok(FrameDraw {
            lengths,
            cumulative: Some(cumulative),
        })
    }

    /// Frames per sequence, in order.
    pub fn lengths(&self) -> &[usize] {
        &self.lengths
    }

    /// The probability of drawing a frame of each sequence.
    pub fn sequence_probabilities(&self) -> Vec<f64> {
        let total: usize = self.lengths.iter().sum();
        match &self.cumulative {
            None => self
                .lengths
                .iter()
                .map(|&len| len as f64 / total.max(1) as f64)
                .collect(),
            Some(c) => {
                let end = c.last().copied().unwrap_or(1.0);
                let mut before = 0.0;
                c.iter()
                    .map(|&v| {
                        let p = (v - before) / end;
                        before = v;
                        p
                    })
                    .collect()
            }
        }
    }

    /// One frame (the set must hold at least one).
    pub fn draw(&self, rng: &mut SplitMix64) -> FrameId {
        let Some(cumulative) = &self.cumulative else {
            return uniform_frame(rng, &self.lengths);
        };
        // Scaled by the sum, so that rounding in the cumulative sums cannot leave a gap at 1.
        let u = rng.next_f64() * cumulative.last().copied().unwrap_or(1.0);
        let sequence = cumulative
            .iter()
            .zip(&self.lengths)
            .position(|(&c, &len)| u < c && len > 0)
            .or_else(|| self.lengths.iter().rposition(|&len| len > 0))
            .unwrap_or(0);
        FrameId {
            sequence,
            frame: rng.below(self.lengths[sequence].max(1)),
        }
    }
}

/// Settings of the Double Siamese pair sampler.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairSamplerConfig {
    /// Probability that a pair is drawn as "similar".
    pub p_similar: f64,
    /// Similar partners are this many frames away (inclusive range).
    pub similar_window: (usize, usize),
    /// Dissimilar partners are at least this many frames away in the same sequence (a
    /// Chebyshev distance between frames of different drives measures the drives, not the
    /// motion, so pairs never cross sequences).
    pub dissimilar_gap: usize,
}

impl Default for PairSamplerConfig {
    fn default() -> Self {
        PairSamplerConfig {
            p_similar: 0.5,
            similar_window: (1, 3),
            dissimilar_gap: 20,
        }
    }
}

/// Two frames and whether they were drawn as similar.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FramePair {
    /// The first member, drawn uniformly over all frames.
    pub first: FrameId,
    /// Its partner, in the same sequence.
    pub second: FrameId,
    /// Whether the partner was drawn within `similar_window` (else at least
    /// `dissimilar_gap` away).
    pub similar: bool,
}

/// Draws Double Siamese pairs over sequences of the given lengths.
#[derive(Debug, Clone)]
pub struct PairSampler {
    config: PairSamplerConfig,
    lengths: Vec<usize>,
    draw: FrameDraw,
    rng: SplitMix64,
}

impl PairSampler {
    /// A sampler over sequences of `lengths` frames, seeded; an error when the settings are out
    /// of range or no sequence is long enough for the pairs they ask for.
    pub fn new(config: PairSamplerConfig, lengths: &[usize], seed: u64) -> Result<Self> {
        Self::with_draw(config, FrameDraw::uniform(lengths), seed)
    }

    /// As `new`, the first member of each pair drawn by `draw`.
    pub fn with_draw(config: PairSamplerConfig, draw: FrameDraw, seed: u64) -> Result<Self> {
        let lengths = draw.lengths().to_vec();
        let (lo, hi) = config.similar_window;
        if !(0.0..=1.0).contains(&config.p_similar) {
            return Err(DataError::Sampler(format!(
                "p_similar {} is not in [0, 1]",
                config.p_similar
            )));
        }
        if lo == 0 || hi < lo {
            return Err(DataError::Sampler(format!(
                "similar_window {lo}..={hi} must be a non-empty range of at least 1 frame"
            )));
        }
        let total: usize = lengths.iter().sum();
        if total == 0 {
            return Err(DataError::Sampler("the pair sampler has no frames".into()));
        }
        let longest = lengths.iter().copied().max().unwrap_or(0);
        if config.p_similar > 0.0 && longest <= lo {
            return Err(DataError::Sampler(format!(
                "similar pairs need a sequence of more than {lo} frames, the longest has {longest}"
            )));
        }
        let dissimilar_possible = longest > config.dissimilar_gap.max(1);
        if config.p_similar < 1.0 && !dissimilar_possible {
            return Err(DataError::Sampler(format!(
                "dissimilar pairs need a sequence of more than {} frames (dissimilar_gap), the longest has {longest}",
                config.dissimilar_gap
            )));
        }
        Ok(PairSampler {
            config,
            lengths,
            draw,
            rng: SplitMix64::new(seed),
        })
    }

    fn any_frame(&mut self) -> FrameId {
        self.draw.draw(&mut self.rng)
    }

    /// Draws the next pair: similar with probability `p_similar`.
    pub fn next_pair(&mut self) -> FramePair {
        let similar = self.rng.next_f64() < self.config.p_similar;
        loop {
            let first = self.any_frame();
            let second = if similar {
                self.similar_partner(first)
            } else {
                self.dissimilar_partner(first)
            };
            if let Some(second) = second {
                return FramePair {
                    first,
                    second,
                    similar,
                };
            }
        }
    }

    fn similar_partner(&mut self, first: FrameId) -> Option<FrameId> {
        let (lo, hi) = self.config.similar_window;
        let len = self.lengths[first.sequence];
        let candidates: Vec<usize> = (lo..=hi)
            .flat_map(|d| [first.frame.checked_sub(d), first.frame.checked_add(d)])
            .flatten()
            .filter(|&f| f < len)
            .collect();
        if candidates.is_empty() {
            return None;
        }
        let frame = candidates[self.rng.below(candidates.len())];
        Some(FrameId {
            sequence: first.sequence,
            frame,
        })
    }

    /// Up to a bounded number of draws; `None` sends the caller to a new first frame (some first
    /// frames of a short single sequence have no partner far enough away).
    fn dissimilar_partner(&mut self, first: FrameId) -> Option<FrameId> {
        const TRIES: usize = 64;
        let len = self.lengths[first.sequence];
        for _ in 0..TRIES {
            let frame = self.rng.below(len);
            if frame.abs_diff(first.frame) >= self.config.dissimilar_gap.max(1) {
                return Some(FrameId {
                    sequence: first.sequence,
                    frame,
                });
            }
        }
        None
    }
}

/// One Double Siamese training sample: two images, their depth inputs, and `delta`.
#[derive(Debug, Clone)]
pub struct DoubleSiameseSample {
    /// Grey image of the first frame, [0, 1].
    pub image_1: ImageF32,
    /// Encoded depth of the first frame, [0, 1], 0 where empty.
    pub depth_1: ImageF32,
    /// Grey image of the second frame, [0, 1].
    pub image_2: ImageF32,
    /// Encoded depth of the second frame, [0, 1], 0 where empty.
    pub depth_2: ImageF32,
    /// Chebyshev distance of the two grey images, [0, 1].
    pub delta: f32,
}

impl DoubleSiameseSample {
    /// The sample, with `delta` computed after box downsampling both images by
    /// `chebyshev_downsample`.
    pub fn new(
        image_1: ImageF32,
        depth_1: ImageF32,
        image_2: ImageF32,
        depth_2: ImageF32,
        chebyshev_downsample: u32,
    ) -> Result<Self> {
        let delta = chebyshev_distance(&image_1, &image_2, chebyshev_downsample)?;
        Ok(DoubleSiameseSample {
            image_1,
            depth_1,
            image_2,
            depth_2,
            delta,
        })
    }
}

/// One Common Edges training sample.
#[derive(Debug, Clone)]
pub struct CommonEdgesSample {
    /// Grey image, [0, 1].
    pub image: ImageF32,
    /// Encoded depth, [0, 1], 0 where empty.
    pub depth: ImageF32,
    /// Edge target in [0, 1] (0 or 1 from [`CommonEdgesSample::new`]).
    pub edges: ImageF32,
}

impl CommonEdgesSample {
    /// The sample with the Canny edges of `image` as its target.
    pub fn new(image: ImageF32, depth: ImageF32, canny: &CannyParams) -> Self {
        let edges = canny_edges(&image, canny);
        CommonEdgesSample {
            image,
            depth,
            edges,
        }
    }
}

/// The frames of an epoch of Common Edges training, shuffled for a seed.
pub fn shuffled_frames(lengths: &[usize], seed: u64) -> Vec<FrameId> {
    let mut frames: Vec<FrameId> = lengths
        .iter()
        .enumerate()
        .flat_map(|(sequence, &len)| (0..len).map(move |frame| FrameId { sequence, frame }))
        .collect();
    SplitMix64::new(seed).shuffle(&mut frames);
    frames
}

#[cfg(test)]
mod tests {
    use super::*;

    fn group(share: Option<f64>, lengths: &[usize]) -> DrawGroup {
        DrawGroup {
            share,
            lengths: lengths.to_vec(),
        }
    }

    #[test]
    fn shared_draws_follow_the_shares_and_leave_unshared_configs_alone() {
        // Without shares the draw is `uniform_frame`'s, bit for bit.
        let plain = FrameDraw::shared(&[group(None, &[40, 72]), group(None, &[5])]).unwrap();
        let (mut a, mut b) = (SplitMix64::new(3), SplitMix64::new(3));
        for _ in 0..100 {
            assert_eq!(plain.draw(&mut a), uniform_frame(&mut b, &[40, 72, 5]));
        }
        // Real frames (2 sequences, 112 frames) take half beside 10000 synthetic ones in 4
        // sequences; by hand: 0.5 * 40/112, 0.5 * 72/112, 0.5 / 4 each.
        let mixed = FrameDraw::shared(&[
            group(Some(0.5), &[40, 72]),
            group(None, &[2500, 2500, 2500, 2500]),
        ])
        .unwrap();
        let expected = [
            0.5 * 40.0 / 112.0,
            0.5 * 72.0 / 112.0,
            0.125,
            0.125,
            0.125,
            0.125,
        ];
        for (p, e) in mixed.sequence_probabilities().iter().zip(expected) {
            assert!((p - e).abs() < 1e-12, "{p} against {e}");
        }
        let mut rng = SplitMix64::new(11);
        let mut counts = [0usize; 6];
        const DRAWS: usize = 40_000;
        for _ in 0..DRAWS {
            let f = mixed.draw(&mut rng);
            assert!(f.frame < mixed.lengths()[f.sequence], "{f:?}");
            counts[f.sequence] += 1;
        }
        for (c, e) in counts.iter().zip(expected) {
            let seen = *c as f64 / DRAWS as f64;
            // Four standard deviations of a binomial share at this count.
            let sd = (e * (1.0 - e) / DRAWS as f64).sqrt();
            assert!((seen - e).abs() < 4.0 * sd, "{seen} against {e}");
        }
        // Every group shared: the shares must sum to 1; an empty sequence is never drawn.
        let all = FrameDraw::shared(&[group(Some(0.25), &[0, 10]), group(Some(0.75), &[10])]);
        let all = all.unwrap();
        assert_eq!(all.sequence_probabilities()[0], 0.0);
        assert!((0..1000).all(|_| all.draw(&mut rng).sequence != 0));
    }

    #[test]
    fn impossible_shares_are_errors() {
        let cases = [
            (
                vec![group(Some(0.0), &[10]), group(None, &[10])],
                "not in (0, 1]",
            ),
            (vec![group(Some(1.5), &[10])], "not in (0, 1]"),
            (vec![group(Some(f64::NAN), &[10])], "not in (0, 1]"),
            (
                vec![group(Some(0.5), &[0]), group(None, &[10])],
                "no frames",
            ),
            (
                vec![group(Some(0.7), &[10]), group(Some(0.6), &[10])],
                "more than 1",
            ),
            (
                vec![group(Some(1.0), &[10]), group(None, &[10])],
                "leaves nothing",
            ),
            (
                vec![group(Some(0.5), &[10]), group(Some(0.3), &[10])],
                "must sum to 1",
            ),
        ];
        for (groups, why) in cases {
            let e = FrameDraw::shared(&groups).unwrap_err().to_string();
            assert!(e.contains(why), "{e} should say {why}");
        }
    }

    #[test]
    fn pair_sampler_draws_first_members_by_the_shares() {
        let cfg = PairSamplerConfig::default();
        let draw = FrameDraw::shared(&[group(Some(0.9), &[100]), group(None, &[300])]).unwrap();
        let mut s = PairSampler::with_draw(cfg, draw, 5).unwrap();
        let first = (0..2000)
            .filter(|_| s.next_pair().first.sequence == 0)
            .count();
        assert!(
            (1700..1900).contains(&first),
            "{first} of 2000 from the shared sequence"
        );
    }

    #[test]
    fn pairs_follow_the_rules_and_the_seed() {
        let cfg = PairSamplerConfig::default();
        let mut s = PairSampler::new(cfg, &[100, 30], 7).unwrap();
        let pairs: Vec<FramePair> = (0..2000).map(|_| s.next_pair()).collect();
        let similar = pairs.iter().filter(|p| p.similar).count();
        assert!((850..1150).contains(&similar), "{similar} similar of 2000");
        for p in &pairs {
            if p.similar {
                assert_eq!(p.first.sequence, p.second.sequence);
                let d = p.first.frame.abs_diff(p.second.frame);
                assert!((1..=3).contains(&d), "{p:?}");
            } else {
                assert_eq!(p.first.sequence, p.second.sequence, "{p:?}");
                assert!(p.first.frame.abs_diff(p.second.frame) >= 20, "{p:?}");
            }
        }
        let mut again = PairSampler::new(cfg, &[100, 30], 7).unwrap();
        assert!(pairs.iter().all(|p| *p == again.next_pair()));
        let mut other = PairSampler::new(cfg, &[100, 30], 8).unwrap();
        assert!(pairs.iter().take(20).any(|p| *p != other.next_pair()));
    }

    #[test]
    fn impossible_settings_are_errors() {
        let cfg = PairSamplerConfig::default();
        assert!(PairSampler::new(cfg, &[15], 1).is_err()); // no frame 20 apart
        assert!(PairSampler::new(cfg, &[1], 1).is_err());
        assert!(PairSampler::new(
            PairSamplerConfig {
                p_similar: 1.5,
                ..cfg
            },
            &[100],
            1
        )
        .is_err());
        assert!(PairSampler::new(
            PairSamplerConfig {
                similar_window: (0, 2),
                ..cfg
            },
            &[100],
            1
        )
        .is_err());
        // Pairs never cross sequences, so two short ones give no dissimilar pair either.
        assert!(PairSampler::new(cfg, &[15, 15], 1).is_err());
        assert!(PairSampler::new(cfg, &[15, 30], 1).is_ok());
    }

    #[test]
    fn rng_is_uniform_enough() {
        let mut r = SplitMix64::new(3);
        let mut counts = [0usize; 5];
        for _ in 0..10_000 {
            counts[r.below(5)] += 1;
        }
        assert!(
            counts.iter().all(|&c| (1800..2200).contains(&c)),
            "{counts:?}"
        );
        let f = shuffled_frames(&[3, 2], 1);
        assert_eq!(f.len(), 5);
        assert_eq!(f, shuffled_frames(&[3, 2], 1));
    }

    #[test]
    fn sample_delta() {
        let a = ImageF32::from_vec(2, 1, vec![0.0, 0.8]).unwrap();
        let b = ImageF32::from_vec(2, 1, vec![0.2, 0.0]).unwrap();
        let s = DoubleSiameseSample::new(a.clone(), a.clone(), b.clone(), b, 1).unwrap();
        assert!((s.delta - 0.8).abs() < 1e-6);
    }
}
