//! Ray-casting geometry of the synthetic scenes: boxes, vertical cylinders and ellipsoids, and a
//! bounding-volume hierarchy over them. `f32` throughout: scenes span a few hundred metres and
//! the camera and LiDAR resolve centimetres at most.

/// A point or direction of the synthetic scenes: world frame (z up), metres, `f32`.
pub type Vec3 = nalgebra::Vector3<f32>;

/// A ray `origin + t * direction`, `direction` unit length.
#[derive(Debug, Clone, Copy)]
pub struct Ray {
    /// Start of the ray.
    pub origin: Vec3,
    /// Unit direction of the ray.
    pub direction: Vec3,
}

/// Smallest ray parameter that counts as a hit, so secondary rays do not hit their own surface.
pub const RAY_EPSILON: f32 = 1e-3;

/// A solid primitive of a synthetic scene, in world coordinates (metres, z up).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Axis-aligned box.
    Cuboid {
        /// The corner of least x, y and z.
        min: Vec3,
        /// The corner of greatest x, y and z.
        max: Vec3,
    },
    /// Vertical cylinder standing on `base` (its centre at the bottom).
    Cylinder {
        /// Centre of the bottom face.
        base: Vec3,
        /// Radius, metres.
        radius: f32,
        /// Height above `base`, metres.
        height: f32,
    },
    /// Axis-aligned ellipsoid.
    Ellipsoid {
        /// The centre.
        centre: Vec3,
        /// Semi-axes along x, y and z, metres.
        radii: Vec3,
    },
}

/// A surface hit: distance along the ray and the outward unit normal.
#[derive(Debug, Clone, Copy)]
pub struct Hit {
    /// Distance along the ray (the ray parameter), metres.
    pub t: f32,
    /// Outward unit normal at the hit.
    pub normal: Vec3,
    /// Index of the shape hit, in the slice the hierarchy was built over.
    pub primitive: u32,
}

/// An axis-aligned bounding box.
#[derive(Debug, Clone, Copy)]
pub struct Aabb {
    /// The corner of least x, y and z.
    pub min: Vec3,
    /// The corner of greatest x, y and z.
    pub max: Vec3,
}

impl Aabb {
    fn empty() -> Self {
        Aabb {
            min: Vec3::repeat(f32::INFINITY),
            max: Vec3::repeat(f32::NEG_INFINITY),
        }
    }

    fn union(&self, o: &Aabb) -> Aabb {
        Aabb {
            min: self.min.inf(&o.min),
            max: self.max.sup(&o.max),
        }
    }

    fn centre(&self) -> Vec3 {
        (self.min + self.max) * 0.5
    }

    /// Slab test with a precomputed inverse direction; the entry distance if hit within `t_max`.
    #[inline]
    fn hit(&self, origin: &Vec3, inv_dir: &Vec3, t_max: f32) -> Option<f32> {
        let mut t0 = RAY_EPSILON;
        let mut t1 = t_max;
        for a in 0..3 {
            let near = (self.min[a] - origin[a]) * inv_dir[a];
            let far = (self.max[a] - origin[a]) * inv_dir[a];
            let (near, far) = if near <= far {
                (near, far)
            } else {
                (far, near)
            };
            // NaN (0 * inf on a slab boundary) must not widen the interval.
            if near > t0 {
                t0 = near;
            }
            if far < t1 {
                t1 = far;
            }
            if t0 > t1 {
                return None;
            }
        }
        Some(t0)
    }
}

impl Shape {
    /// The axis-aligned box enclosing the shape.
    pub fn bounds(&self) -> Aabb {
        match *self {
            Shape::Cuboid { min, max } => Aabb { min, max },
            Shape::Cylinder {
                base,
                radius,
                height,
            } => Aabb {
                min: base - Vec3::new(radius, radius, 0.0),
                max: base + Vec3::new(radius, radius, height),
            },
            Shape::Ellipsoid { centre, radii } => Aabb {
                min: centre - radii,
                max: centre + radii,
            },
        }
    }

    /// Nearest intersection with `t` in `(RAY_EPSILON, t_max)`, with the outward normal.
    pub fn intersect(&self, ray: &Ray, inv_dir: &Vec3, t_max: f32) -> Option<(f32, Vec3)> {
        match *self {
            Shape::Cuboid { min, max } => {
                let b = Aabb { min, max };
                let t = b.hit(&ray.origin, inv_dir, t_max)?;
                if t <= RAY_EPSILON {
                    return None; // origin inside the box: boxes are solid, no exit hits
                }
                let p = ray.origin + ray.direction * t;
                // The face whose plane the hit lies on (closest in relative terms).
                let mut best = (f32::INFINITY, Vec3::zeros());
                for a in 0..3 {
                    let size = (max[a] - min[a]).max(1e-6);
                    let dmin = (p[a] - min[a]).abs() / size;
                    let dmax = (p[a] - max[a]).abs() / size;
                    let mut n = Vec3::zeros();
                    if dmin < best.0 {
                        n[a] = -1.0;
                        best = (dmin, n);
                    }
                    let mut n = Vec3::zeros();
                    if dmax < best.0 {
                        n[a] = 1.0;
                        best = (dmax, n);
                    }
                }
                Some((t, best.1))
            }
            Shape::Cylinder {
                base,
                radius,
                height,
            } => {
                let o = ray.origin - base;
                let d = ray.direction;
                let mut best: Option<(f32, Vec3)> = None;
                // Side: |(o + t d)_xy| = r.
                let a = d.x * d.x + d.y * d.y;
                if a > 1e-12 {
                    let b = o.x * d.x + o.y * d.y;
                    let c = o.x * o.x + o.y * o.y - radius * radius;
                    let disc = b * b - a * c;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / a;
                        if t > RAY_EPSILON && t < t_max {
                            let z = o.z + t * d.z;
                            if (0.0..=height).contains(&z) {
                                let px = o.x + t * d.x;
                                let py = o.y + t * d.y;
                                best = Some((t, Vec3::new(px / radius, py / radius, 0.0)));
                            }
                        }
                    }
                }
                // Top cap.
                if d.z.abs() > 1e-12 {
                    let t = (height - o.z) / d.z;
                    if t > RAY_EPSILON && t < best.map_or(t_max, |b| b.0) {
                        let px = o.x + t * d.x;
                        let py = o.y + t * d.y;
                        if px * px + py * py <= radius * radius && o.z > height {
                            best = Some((t, Vec3::new(0.0, 0.0, 1.0)));
                        }
                    }
                }
                best
            }
            Shape::Ellipsoid { centre, radii } => {
                // In the unit-sphere space of the ellipsoid.
                let o = (ray.origin - centre).component_div(&radii);
                let d = ray.direction.component_div(&radii);
                let a = d.dot(&d);
                let b = o.dot(&d);
                let c = o.dot(&o) - 1.0;
                let disc = b * b - a * c;
                if disc < 0.0 {
                    return None;
                }
                let t = (-b - disc.sqrt()) / a;
                if t <= RAY_EPSILON || t >= t_max {
                    return None;
                }
                let p = o + d * t;
                let n = p.component_div(&radii).normalize();
                Some((t, n))
            }
        }
    }
}

/// A bounding-volume hierarchy over shapes (median split on the longest centroid axis).
pub struct Bvh {
    nodes: Vec<Node>,
    /// Shape indices, leaves referring to contiguous runs.
    order: Vec<u32>,
}

struct Node {
    bounds: Aabb,
    /// Leaf: first index into `order` and count; inner: left child index (right = left + 1).
    start: u32,
    count: u32,
    left: u32,
}

const BVH_LEAF_SIZE: usize = 4;

impl Bvh {
    /// Builds the hierarchy over `shapes`, whose order later hits refer to.
    pub fn build(shapes: &[Shape]) -> Self {
        let bounds: Vec<Aabb> = shapes.iter().map(Shape::bounds).collect();
        let mut order: Vec<u32> = (0..shapes.len() as u32).collect();
        let mut nodes = vec![Node {
            bounds: Aabb::empty(),
            start: 0,
            count: 0,
            left: 0,
        }];
        // Explicit work list instead of recursion: (node, start, end).
        let mut work = vec![(0usize, 0usize, shapes.len())];
        while let Some((node, start, end)) = work.pop() {
            let b = order[start..end]
                .iter()
                .fold(Aabb::empty(), |acc, &i| acc.union(&bounds[i as usize]));
            nodes[node].bounds = b;
            if end - start <= BVH_LEAF_SIZE {
                nodes[node].start = start as u32;
                nodes[node].count = (end - start) as u32;
                continue;
            }
            let c = order[start..end].iter().fold(Aabb::empty(), |acc, &i| {
                let p = bounds[i as usize].centre();
                acc.union(&Aabb { min: p, max: p })
            });
            let extent = c.max - c.min;
            let axis = if extent.x >= extent.y && extent.x >= extent.z {
                0
            } else if extent.y >= extent.z {
                1
            } else {
                2
            };
            let mid = (start + end) / 2;
            order[start..end].select_nth_unstable_by(mid - start, |&a, &b| {
                bounds[a as usize].centre()[axis].total_cmp(&bounds[b as usize].centre()[axis])
            });
            let left = nodes.len();
            nodes.push(Node {
                bounds: Aabb::empty(),
                start: 0,
                count: 0,
                left: 0,
            });
            nodes.push(Node {
                bounds: Aabb::empty(),
                start: 0,
                count: 0,
                left: 0,
            });
            nodes[node].left = left as u32;
            work.push((left, start, mid));
            work.push((left + 1, mid, end));
        }
        Bvh { nodes, order }
    }

    /// Nearest hit among `shapes` (the slice the hierarchy was built over) closer than `t_max`.
    pub fn intersect(&self, shapes: &[Shape], ray: &Ray, t_max: f32) -> Option<Hit> {
        self.traverse(shapes, ray, t_max, false)
    }

    /// Whether anything lies along the ray closer than `t_max` (shadow rays): stops at the
    /// first hit instead of searching for the nearest.
    pub fn occluded(&self, shapes: &[Shape], ray: &Ray, t_max: f32) -> bool {
        self.traverse(shapes, ray, t_max, true).is_some()
    }

    /// Front-to-back traversal: the nearer child is visited first, so the nearest hit found
    /// early prunes the farther subtree.
    fn traverse(&self, shapes: &[Shape], ray: &Ray, t_max: f32, any_hit: bool) -> Option<Hit> {
        if shapes.is_empty() {
            return None;
        }
        let inv = Vec3::new(
            1.0 / ray.direction.x,
            1.0 / ray.direction.y,
            1.0 / ray.direction.z,
        );
        self.nodes[0].bounds.hit(&ray.origin, &inv, t_max)?;
        let mut best: Option<Hit> = None;
        let mut limit = t_max;
        // (node, entry distance): nodes are pushed only after their box was hit.
        let mut stack = [(0u32, 0f32); 64];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let (index, entry) = stack[top];
            if entry > limit {
                continue;
            }
            let node = &self.nodes[index as usize];
            if node.count > 0 {
                for &i in &self.order[node.start as usize..(node.start + node.count) as usize] {
                    if let Some((t, normal)) = shapes[i as usize].intersect(ray, &inv, limit) {
                        limit = t;
                        best = Some(Hit {
                            t,
                            normal,
                            primitive: i,
                        });
                        if any_hit {
                            return best;
                        }
                    }
                }
                continue;
            }
            let (l, r) = (node.left, node.left + 1);
            let tl = self.nodes[l as usize].bounds.hit(&ray.origin, &inv, limit);
            let tr = self.nodes[r as usize].bounds.hit(&ray.origin, &inv, limit);
            match (tl, tr) {
                (Some(a), Some(b)) => {
                    // Farther one below, nearer one on top.
                    let (near, far) = if a <= b {
                        ((l, a), (r, b))
                    } else {
                        ((r, b), (l, a))
                    };
                    stack[top] = far;
                    stack[top + 1] = near;
                    top += 2;
                }
                (Some(a), None) => {
                    stack[top] = (l, a);
                    top += 1;
                }
                (None, Some(b)) => {
                    stack[top] = (r, b);
                    top += 1;
                }
                (None, None) => {}
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(o: [f32; 3], d: [f32; 3]) -> Ray {
        Ray {
            origin: Vec3::from(o),
            direction: Vec3::from(d).normalize(),
        }
    }

    #[test]
    fn shapes_by_hand() {
        let inv = |r: &Ray| {
            Vec3::new(
                1.0 / r.direction.x,
                1.0 / r.direction.y,
                1.0 / r.direction.z,
            )
        };
        let b = Shape::Cuboid {
            min: Vec3::new(5.0, -1.0, 0.0),
            max: Vec3::new(6.0, 1.0, 2.0),
        };
        let r = ray([0.0, 0.0, 1.0], [1.0, 0.0, 0.0]);
        let (t, n) = b.intersect(&r, &inv(&r), 100.0).unwrap();
        assert!((t - 5.0).abs() < 1e-5 && n == Vec3::new(-1.0, 0.0, 0.0));
        let c = Shape::Cylinder {
            base: Vec3::new(10.0, 0.0, 0.0),
            radius: 0.5,
            height: 3.0,
        };
        let (t, n) = c.intersect(&r, &inv(&r), 100.0).unwrap();
        assert!((t - 9.5).abs() < 1e-5 && (n - Vec3::new(-1.0, 0.0, 0.0)).norm() < 1e-5);
        let r_down = ray([10.0, 0.0, 5.0], [0.0, 0.0, -1.0]);
        let (t, n) = c.intersect(&r_down, &inv(&r_down), 100.0).unwrap();
        assert!((t - 2.0).abs() < 1e-5 && n == Vec3::new(0.0, 0.0, 1.0));
        let e = Shape::Ellipsoid {
            centre: Vec3::new(20.0, 0.0, 1.0),
            radii: Vec3::new(2.0, 1.0, 1.0),
        };
        let (t, _) = e.intersect(&r, &inv(&r), 100.0).unwrap();
        assert!((t - 18.0).abs() < 1e-4);
        assert!(e.intersect(&r, &inv(&r), 10.0).is_none());
    }

    #[test]
    fn bvh_equals_brute_force() {
        let mut shapes = Vec::new();
        for i in 0..200 {
            let x = (i * 37 % 101) as f32;
            let y = (i * 53 % 31) as f32 - 15.0;
            shapes.push(match i % 3 {
                0 => Shape::Cuboid {
                    min: Vec3::new(x, y, 0.0),
                    max: Vec3::new(x + 2.0, y + 1.0, 3.0),
                },
                1 => Shape::Cylinder {
                    base: Vec3::new(x, y, 0.0),
                    radius: 0.3,
                    height: 5.0,
                },
                _ => Shape::Ellipsoid {
                    centre: Vec3::new(x, y, 4.0),
                    radii: Vec3::new(1.5, 1.5, 1.0),
                },
            });
        }
        let bvh = Bvh::build(&shapes);
        for k in 0..500 {
            let a = k as f32 * 0.0123;
            let r = ray(
                [-5.0, 0.0, 1.5],
                [a.cos(), a.sin() * 0.8, ((k % 7) as f32 - 3.0) * 0.05],
            );
            let inv = Vec3::new(
                1.0 / r.direction.x,
                1.0 / r.direction.y,
                1.0 / r.direction.z,
            );
            let brute = shapes
                .iter()
                .filter_map(|s| s.intersect(&r, &inv, 500.0))
                .map(|h| h.0)
                .fold(f32::INFINITY, f32::min);
            let fast = bvh
                .intersect(&shapes, &r, 500.0)
                .map_or(f32::INFINITY, |h| h.t);
            assert_eq!(brute, fast, "ray {k}");
        }
    }
}
