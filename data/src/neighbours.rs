//! Nearest-neighbour distances between point sets through a hashed voxel grid: how well two
//! scans moved into one frame agree (pose checks, local-map reports). Exact within `radius`;
//! farther neighbours are reported as `None`, which keeps every query bounded.

use std::collections::HashMap;

use nalgebra::Point3;

/// The points of a set bucketed by cells of `radius`, so that every neighbour within `radius`
/// of a query lies in the 27 cells around it.
pub struct VoxelGrid {
    cell: f64,
    cells: HashMap<(i64, i64, i64), Vec<Point3<f64>>>,
}

impl VoxelGrid {
    /// `radius` must be positive and finite.
    pub fn new(points: impl IntoIterator<Item = Point3<f64>>, radius: f64) -> Self {
        assert!(
            radius > 0.0 && radius.is_finite(),
            "radius must be positive"
        );
        let mut cells: HashMap<(i64, i64, i64), Vec<Point3<f64>>> = HashMap::new();
        for p in points {
            if p.coords.iter().all(|v| v.is_finite()) {
                cells.entry(Self::key(radius, &p)).or_default().push(p);
            }
        }
        VoxelGrid {
            cell: radius,
            cells,
        }
    }

    fn key(cell: f64, p: &Point3<f64>) -> (i64, i64, i64) {
        (
            (p.x / cell).floor() as i64,
            (p.y / cell).floor() as i64,
            (p.z / cell).floor() as i64,
        )
    }

    /// The distance to the nearest point of the set, if one lies within the radius.
    pub fn nearest(&self, q: &Point3<f64>) -> Option<f64> {
        if !q.coords.iter().all(|v| v.is_finite()) {
            return None;
        }
        let (kx, ky, kz) = Self::key(self.cell, q);
        let mut best = f64::INFINITY;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(points) = self.cells.get(&(kx + dx, ky + dy, kz + dz)) {
                        for p in points {
                            best = best.min((p - q).norm_squared());
                        }
                    }
                }
            }
        }
        let d = best.sqrt();
        (d <= self.cell).then_some(d)
    }
}

/// The median of the nearest-neighbour distances from `queries` to `grid`, counting a query
/// without a neighbour within the radius as the radius itself (so a bad alignment cannot look
/// good by dropping its worst points); `None` for no queries.
pub fn median_nearest_distance(grid: &VoxelGrid, queries: &[Point3<f64>]) -> Option<f64> {
    let mut d: Vec<f64> = queries
        .iter()
        .map(|q| grid.nearest(q).unwrap_or(grid.cell))
        .collect();
    if d.is_empty() {
        return None;
    }
    d.sort_by(f64::total_cmp);
    Some(d[d.len() / 2])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_matches_brute_force() {
        let points: Vec<Point3<f64>> = (0..500)
            .map(|i| {
                let t = i as f64;
                Point3::new((t * 0.37).sin() * 5.0, (t * 0.11).cos() * 5.0, t * 0.01)
            })
            .collect();
        let grid = VoxelGrid::new(points.iter().copied(), 1.0);
        for k in 0..200 {
            let t = k as f64 * 0.7;
            let q = Point3::new(t.sin() * 5.5, t.cos() * 4.0, (k % 7) as f64 * 0.5);
            let brute = points
                .iter()
                .map(|p| (p - q).norm())
                .fold(f64::INFINITY, f64::min);
            match grid.nearest(&q) {
                Some(d) => assert!((d - brute).abs() < 1e-12, "{d} vs {brute}"),
                None => assert!(brute > 1.0, "missed a neighbour at {brute}"),
            }
        }
        let m = median_nearest_distance(&grid, &points).unwrap();
        assert_eq!(m, 0.0);
    }
}
