//! Synthetic data engine (issue 5): procedural indoor rooms and outdoor streets, scanned by a
//! virtual depth camera (indoor) or a spinning LiDAR (outdoor) with range noise and holes, fused
//! into fragments, paired with a chosen overlap and the exact ground truth.

use crate::trainer::{Rng, Sample};
use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use sgnet_geom::{grid_subsample, Rigid, VoxelOrder};

pub use crate::data::Mixed;
pub use crate::self_pairs::{SelfPairs, MAX_VIEW_SUPERPOINTS};

/// Scene primitives: ray casting is analytic.
#[derive(Debug, Clone)]
enum Shape {
    /// Box seen from outside: centre, half extents, turned by `yaw` about z.
    Box { c: Vector3<f64>, half: Vector3<f64>, yaw: f64 },
    /// Sphere (balls, lamps, rounded clutter).
    Sphere { c: Vector3<f64>, r: f64 },
    /// The inside of an axis-aligned box (a room's walls, floor and ceiling).
    Room { lo: Vector3<f64>, hi: Vector3<f64> },
    /// Vertical cylinder (axis z) from z0 to z1.
    Cylinder { c: [f64; 2], r: f64, z0: f64, z1: f64 },
    /// The plane z = h (ground).
    Ground { h: f64 },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneKind {
    Indoor,
    Outdoor,
}

#[derive(Debug, Clone)]
pub struct Scene {
    kind: SceneKind,
    shapes: Vec<Shape>,
    /// Where a sensor may stand: x, y range and height.
    area: ([f64; 2], [f64; 2], f64),
}

fn ray_box(o: &Vector3<f64>, d: &Vector3<f64>, lo: &Vector3<f64>, hi: &Vector3<f64>) -> Option<(f64, f64)> {
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    for k in 0..3 {
        if d[k].abs() < 1e-12 {
            if o[k] < lo[k] || o[k] > hi[k] {
                return None;
            }
            continue;
        }
        let (a, b) = ((lo[k] - o[k]) / d[k], (hi[k] - o[k]) / d[k]);
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    (t1 >= t0.max(0.0)).then_some((t0, t1))
}

impl Scene {
    /// Nearest hit distance along the unit ray (o, d), if any within `max`.
    fn cast(&self, o: &Vector3<f64>, d: &Vector3<f64>, max: f64) -> Option<f64> {
        let mut best = max;
        for s in &self.shapes {
            let t = match s {
                Shape::Box { c, half, yaw } => {
                    // the ray in the box frame: translate, then turn by −yaw
                    let (sn, cs) = yaw.sin_cos();
                    let turn = |v: Vector3<f64>| Vector3::new(cs * v.x + sn * v.y, -sn * v.x + cs * v.y, v.z);
                    ray_box(&turn(o - c), &turn(*d), &-half, half).map(|(t0, _)| t0).filter(|&t| t > 1e-6)
                }
                Shape::Sphere { c, r } => {
                    let oc = o - c;
                    let b = oc.dot(d);
                    let disc = b * b - (oc.norm_squared() - r * r);
                    (disc >= 0.0).then(|| -b - disc.sqrt()).filter(|&t| t > 1e-6)
                }
                Shape::Room { lo, hi } => ray_box(o, d, lo, hi).map(|(_, t1)| t1).filter(|&t| t > 1e-6),
                Shape::Ground { h } => (d.z.abs() > 1e-9).then(|| (h - o.z) / d.z).filter(|&t| t > 1e-6),
                Shape::Cylinder { c, r, z0, z1 } => {
                    let (ox, oy) = (o.x - c[0], o.y - c[1]);
                    let a = d.x * d.x + d.y * d.y;
                    let b = 2.0 * (ox * d.x + oy * d.y);
                    let cc = ox * ox + oy * oy - r * r;
                    let disc = b * b - 4.0 * a * cc;
                    if a < 1e-12 || disc < 0.0 {
                        None
                    } else {
                        let t = (-b - disc.sqrt()) / (2.0 * a);
                        let z = o.z + t * d.z;
                        (t > 1e-6 && z >= *z0 && z <= *z1).then_some(t)
                    }
                }
            };
            if let Some(t) = t {
                if t < best {
                    best = t;
                }
            }
        }
        (best < max).then_some(best)
    }

    /// A random room (3–7 m × 3–7 m × 2.5–3.2 m) furnished with turned boxes (cabinets,
    /// clutter), tables and chairs built from slabs and legs, shelves on the walls, cylinders and
    /// spheres: many distinct corners, edges and curved patches at superpoint scale.
    pub fn indoor(rng: &mut Rng) -> Scene {
        let (w, l, h) = (3.0 + 4.0 * rng.uniform(), 3.0 + 4.0 * rng.uniform(), 2.5 + 0.7 * rng.uniform());
        let mut shapes = vec![Shape::Room { lo: Vector3::new(0.0, 0.0, 0.0), hi: Vector3::new(w, l, h) }];
        let at = |rng: &mut Rng, margin: f64| {
            (margin + rng.uniform() * (w - 2.0 * margin).max(0.1), margin + rng.uniform() * (l - 2.0 * margin).max(0.1))
        };
        let slab = |shapes: &mut Vec<Shape>, c: Vector3<f64>, half: Vector3<f64>, yaw: f64| {
            shapes.push(Shape::Box { c, half, yaw })
        };
        let yaw_of = |rng: &mut Rng| {
            if rng.uniform() < 0.5 {
                (rng.uniform() * 4.0).floor() * std::f64::consts::FRAC_PI_2
            } else {
                rng.uniform() * std::f64::consts::TAU
            }
        };
        // cabinets, boxes and clutter, on the floor or on top of something
        for _ in 0..4 + (rng.uniform() * 8.0) as usize {
            let half = Vector3::new(0.1 + 0.6 * rng.uniform(), 0.1 + 0.6 * rng.uniform(), 0.05 + 0.8 * rng.uniform());
            let (x, y) = at(rng, 0.3);
            let z0 = if rng.uniform() < 0.75 { 0.0 } else { 0.7 + 0.3 * rng.uniform() };
            slab(&mut shapes, Vector3::new(x, y, z0 + half.z), half, yaw_of(rng));
        }
        // tables and chairs: a top on four legs (chairs with a back)
        for _ in 0..1 + (rng.uniform() * 4.0) as usize {
            let chair = rng.uniform() < 0.5;
            let (hx, hy) = if chair {
                (0.2 + 0.05 * rng.uniform(), 0.2 + 0.05 * rng.uniform())
            } else {
                (0.3 + 0.5 * rng.uniform(), 0.3 + 0.3 * rng.uniform())
            };
            let top = if chair { 0.42 + 0.06 * rng.uniform() } else { 0.7 + 0.1 * rng.uniform() };
            let (x, y) = at(rng, 0.6);
            let yaw = yaw_of(rng);
            let (sn, cs) = yaw.sin_cos();
            let place = |u: f64, v: f64| Vector3::new(x + cs * u - sn * v, y + sn * u + cs * v, 0.0);
            slab(&mut shapes, place(0.0, 0.0) + Vector3::new(0.0, 0.0, top), Vector3::new(hx, hy, 0.02), yaw);
            let leg = 0.02 + 0.02 * rng.uniform();
            for (su, sv) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
                let c = place(su * (hx - leg), sv * (hy - leg)) + Vector3::new(0.0, 0.0, top / 2.0);
                slab(&mut shapes, c, Vector3::new(leg, leg, top / 2.0), yaw);
            }
            if chair {
                let back = 0.35 + 0.1 * rng.uniform();
                let c = place(-(hx - 0.02), 0.0) + Vector3::new(0.0, 0.0, top + back / 2.0);
                slab(&mut shapes, c, Vector3::new(0.02, hy, back / 2.0), yaw);
            }
        }
        // shelves and frames on the walls
        for _ in 0..(rng.uniform() * 4.0) as usize {
            let along = 0.2 + 0.6 * rng.uniform();
            let depth = 0.02 + 0.2 * rng.uniform();
            let z = 0.8 + (h - 1.2) * rng.uniform();
            let hz = 0.02 + 0.3 * rng.uniform();
            let c = match (rng.uniform() * 4.0) as usize {
                0 => Vector3::new(depth, along + rng.uniform() * (l - 2.0 * along), z),
                1 => Vector3::new(w - depth, along + rng.uniform() * (l - 2.0 * along), z),
                2 => Vector3::new(along + rng.uniform() * (w - 2.0 * along), depth, z),
                _ => Vector3::new(along + rng.uniform() * (w - 2.0 * along), l - depth, z),
            };
            let across_x = c.y <= depth + 1e-9 || c.y >= l - depth - 1e-9;
            let half = if across_x { Vector3::new(along, depth, hz) } else { Vector3::new(depth, along, hz) };
            slab(&mut shapes, c, half, 0.0);
        }
        for _ in 0..(rng.uniform() * 4.0) as usize {
            let r = 0.05 + 0.25 * rng.uniform();
            let (x, y) = at(rng, r + 0.05);
            shapes.push(Shape::Cylinder { c: [x, y], r, z0: 0.0, z1: 0.4 + 1.5 * rng.uniform() });
        }
        for _ in 0..(rng.uniform() * 4.0) as usize {
            let r = 0.08 + 0.25 * rng.uniform();
            let (x, y) = at(rng, r + 0.05);
            let z = if rng.uniform() < 0.5 { r } else { 0.75 + r };
            shapes.push(Shape::Sphere { c: Vector3::new(x, y, z), r });
        }
        Scene { kind: SceneKind::Indoor, shapes, area: ([0.6, w - 0.6], [0.6, l - 0.6], 1.2 + 0.6 * rng.uniform()) }
    }

    /// A random street: ground, building blocks on both sides, poles, car-like boxes.
    pub fn outdoor(rng: &mut Rng) -> Scene {
        let len = 120.0;
        let width = 12.0 + 10.0 * rng.uniform();
        let mut shapes = vec![Shape::Ground { h: 0.0 }];
        let mut x = -len / 2.0;
        while x < len / 2.0 {
            let bl = 8.0 + 20.0 * rng.uniform();
            for side in [-1.0, 1.0] {
                let depth = 8.0 + 10.0 * rng.uniform();
                let y0 = side * (width / 2.0 + 2.0 * rng.uniform());
                let (ya, yb) = if side < 0.0 { (y0 - depth, y0) } else { (y0, y0 + depth) };
                let top = 4.0 + 15.0 * rng.uniform();
                shapes.push(Shape::Box {
                    c: Vector3::new(x + bl * 0.45, (ya + yb) / 2.0, top / 2.0),
                    half: Vector3::new(bl * 0.45, (yb - ya) / 2.0, top / 2.0),
                    yaw: 0.0,
                });
            }
            x += bl;
        }
        for _ in 0..30 {
            let (px, side) = ((rng.uniform() - 0.5) * len, if rng.uniform() < 0.5 { -1.0 } else { 1.0 });
            shapes.push(Shape::Cylinder {
                c: [px, side * (width / 2.0 - 0.5)],
                r: 0.1 + 0.15 * rng.uniform(),
                z0: 0.0,
                z1: 3.0 + 5.0 * rng.uniform(),
            });
        }
        for _ in 0..25 {
            let (cx, cy) = ((rng.uniform() - 0.5) * len, (rng.uniform() - 0.5) * (width - 3.0));
            let yaw = (rng.uniform() - 0.5) * 0.6;
            shapes.push(Shape::Box { c: Vector3::new(cx, cy, 0.75), half: Vector3::new(2.1, 0.9, 0.75), yaw });
        }
        Scene { kind: SceneKind::Outdoor, shapes, area: ([-len / 4.0, len / 4.0], [-1.0, 1.0], 1.73) }
    }

    /// One scan from a sensor pose (sensor → world); points in the sensor frame.
    fn scan(&self, pose: &Rigid, rng: &mut Rng) -> Vec<[f32; 3]> {
        let o = pose.translation;
        let mut out = Vec::new();
        let mut shoot = |dir_s: Vector3<f64>, max: f64, sigma: f64, rng: &mut Rng| {
            let d = pose.rotation * dir_s;
            if let Some(t) = self.cast(&o, &d, max) {
                if rng.uniform() < 0.03 {
                    return; // dropout: holes
                }
                // Box–Muller range noise
                let g = (-2.0 * (rng.uniform().max(1e-12)).ln()).sqrt() * (std::f64::consts::TAU * rng.uniform()).cos();
                let t = t + g * sigma * (1.0 + t * t * 0.02);
                let p = dir_s * t;
                out.push([p.x as f32, p.y as f32, p.z as f32]);
            }
        };
        match self.kind {
            SceneKind::Indoor => {
                // depth camera: 58°×45° field of view, looking along +x of the sensor frame
                // 120 × 90 rays: ~2.5 cm apart at 3 m, the fragment voxel (denser rays are
                // averaged away by the grid and only cost generation time)
                let (nw, nh) = (120, 90);
                for v in 0..nh {
                    for u in 0..nw {
                        let ax = ((u as f64 + 0.5) / nw as f64 - 0.5) * 58f64.to_radians();
                        let ay = ((v as f64 + 0.5) / nh as f64 - 0.5) * 45f64.to_radians();
                        shoot(Vector3::new(1.0, ax.tan(), ay.tan()).normalize(), 6.0, 0.004, rng);
                    }
                }
            }
            SceneKind::Outdoor => {
                // 32-beam spinning LiDAR, −25°…+5° elevation, 0.4° azimuth
                for b in 0..32 {
                    let el = (-25.0 + 30.0 * b as f64 / 31.0f64).to_radians();
                    for a in 0..900 {
                        let az = (a as f64 * 0.4).to_radians();
                        shoot(Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()), 80.0, 0.02, rng);
                    }
                }
            }
        }
        out
    }

    /// A random sensor pose inside the free area; indoor cameras yaw freely and pitch a little.
    fn random_pose(&self, rng: &mut Rng) -> Rigid {
        let (xr, yr, z) = self.area;
        let t = Vector3::new(xr[0] + rng.uniform() * (xr[1] - xr[0]), yr[0] + rng.uniform() * (yr[1] - yr[0]), z);
        let yaw = rng.uniform() * std::f64::consts::TAU;
        let pitch = if self.kind == SceneKind::Indoor { (rng.uniform() - 0.5) * 0.6 } else { 0.0 };
        let r =
            Rotation3::from_axis_angle(&Vector3::z_axis(), yaw) * Rotation3::from_axis_angle(&Vector3::y_axis(), pitch);
        Rigid::new(*r.matrix(), t)
    }

    /// A pose moved from `p` by up to `step` metres and `turn` radians of yaw.
    fn nearby_pose(&self, p: &Rigid, step: f64, turn: f64, rng: &mut Rng) -> Rigid {
        let dt = Vector3::new(rng.uniform() - 0.5, rng.uniform() - 0.5, (rng.uniform() - 0.5) * 0.2) * (2.0 * step);
        let dyaw = (rng.uniform() - 0.5) * 2.0 * turn;
        let r: Matrix3<f64> =
            *Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::z()), dyaw).matrix() * p.rotation;
        let mut t = p.translation + dt;
        let (xr, yr, _) = self.area;
        t.x = t.x.clamp(xr[0], xr[1]);
        t.y = t.y.clamp(yr[0], yr[1]);
        Rigid::new(r, t)
    }

    /// A fragment: `views` scans from nearby poses fused in the frame of the first pose.
    fn fragment(&self, pose: &Rigid, views: usize, voxel: f32, rng: &mut Rng) -> Vec<[f32; 3]> {
        self.fragment_spread(pose, views, voxel, (0.15, 0.3), rng)
    }

    /// [`Self::fragment`] whose extra views move up to `spread` = (metres, radians of yaw).
    fn fragment_spread(
        &self,
        pose: &Rigid,
        views: usize,
        voxel: f32,
        spread: (f64, f64),
        rng: &mut Rng,
    ) -> Vec<[f32; 3]> {
        let inv = pose.inverse();
        let mut pts = Vec::new();
        for v in 0..views.max(1) {
            let p = if v == 0 { *pose } else { self.nearby_pose(pose, spread.0, spread.1, rng) };
            let local = p.apply_all(&self.scan(&p, rng)); // world
            pts.extend(inv.apply_all(&local));
        }
        grid_subsample(&pts, voxel, VoxelOrder::Sorted)
    }
}

/// Fraction of `src` points (moved by `t`) within `radius` of `ref_`.
pub fn overlap(src: &[[f32; 3]], ref_: &[[f32; 3]], t: &Rigid, radius: f32) -> f64 {
    let index = sgnet_geom::CloudIndex::new(ref_);
    let r2 = radius * radius;
    let hits = src.iter().filter(|p| index.nearest(&t.apply(p)).is_some_and(|(_, d)| d < r2)).count();
    hits as f64 / src.len().max(1) as f64
}

/// One synthetic pair with overlap (at `radius`) in [min_overlap, max_overlap], or None after
/// a few tries. Indoor: 2.5 cm fragments of 3 fused views; outdoor: single sweeps at 0.3 m.
pub fn synth_pair(kind: SceneKind, rng: &mut Rng, min_overlap: f64, max_overlap: f64) -> Option<Sample> {
    let scene = match kind {
        SceneKind::Indoor => Scene::indoor(rng),
        SceneKind::Outdoor => Scene::outdoor(rng),
    };
    let (voxel, views, radius, step, turn) = match kind {
        SceneKind::Indoor => (0.025, 3, 0.05, 1.0, 1.2),
        SceneKind::Outdoor => (0.3, 1, 0.3, 10.0, 0.3),
    };
    for _ in 0..3 {
        let p_ref = scene.random_pose(rng);
        let ref_points = scene.fragment(&p_ref, views, voxel, rng);
        if ref_points.len() < 500 {
            continue;
        }
        // the source pose is retried against the same reference fragment
        for _ in 0..4 {
            let p_src = scene.nearby_pose(&p_ref, step, turn, rng);
            let src_points = scene.fragment(&p_src, views, voxel, rng);
            if src_points.len() < 500 {
                continue;
            }
            // src fragment coordinates → world → ref fragment coordinates
            let transform = p_ref.inverse().compose(&p_src);
            let ov = overlap(&src_points, &ref_points, &transform, radius as f32);
            if (min_overlap..=max_overlap).contains(&ov) {
                return Some(Sample { name: String::new(), ref_points: ref_points.clone(), src_points, transform });
            }
        }
    }
    None
}

/// Scans of one scene and their exact poses (pose k maps scan k into scan 0's frame).
pub struct Sequence {
    pub scans: Vec<Vec<[f32; 3]>>,
    pub poses: Vec<Rigid>,
}

/// A sequence of `n` scans of one scene from a moving sensor (issue 20's generated
/// reconstructions): each pose a step from the last (indoor: ≤ 0.4 m and 0.35 rad of yaw; outdoor:
/// ≤ 4 m and 0.2 rad), retried until the new scan overlaps the previous one by at least
/// `min_overlap`. Each scan is in its own sensor frame (indoor: fragments of 8 fused views within
/// 0.3 m and 0.8 rad of its pose, at 2.5 cm; outdoor: single sweeps at 0.3 m); pose k maps scan k into scan 0's frame, exactly.
/// `None` when a step finds no such overlap in 20 tries.
pub fn synth_sequence(kind: SceneKind, rng: &mut Rng, n: usize, min_overlap: f64) -> Option<Sequence> {
    let scene = match kind {
        SceneKind::Indoor => Scene::indoor(rng),
        SceneKind::Outdoor => Scene::outdoor(rng),
    };
    // indoor scans as 3DMatch's fragments: several depth frames of a short camera sweep fused
    let (voxel, views, spread, radius, step, turn) = match kind {
        SceneKind::Indoor => (0.025, 8, (0.3, 0.8), 0.05, 0.4, 0.35),
        SceneKind::Outdoor => (0.3, 1, (0.0, 0.0), 0.3, 4.0, 0.2),
    };
    let first = (0..20).find_map(|_| {
        let p = scene.random_pose(rng);
        let pts = scene.fragment_spread(&p, views, voxel, spread, rng);
        (pts.len() >= 500).then_some((p, pts))
    })?;
    let mut world = vec![first.0];
    let mut scans = vec![first.1];
    while scans.len() < n {
        let last = *world.last().expect("one scan");
        let next = (0..20).find_map(|_| {
            let p = scene.nearby_pose(&last, step, turn, rng);
            let pts = scene.fragment_spread(&p, views, voxel, spread, rng);
            let t = last.inverse().compose(&p);
            let prev = scans.last().expect("one scan");
            (pts.len() >= 500 && overlap(&pts, prev, &t, radius as f32) >= min_overlap).then_some((p, pts))
        })?;
        world.push(next.0);
        scans.push(next.1);
    }
    let to_first = world[0].inverse();
    Some(Sequence { scans, poses: world.iter().map(|p| to_first.compose(p)).collect() })
}

/// Writes a pairs folder (the layout of shared/data/pairs): src_xyz.ply, tgt_xyz.ply, gt.txt
/// (src → tgt) and SOURCE.md.
pub fn write_pair(s: &Sample, dir: &std::path::Path, note: &str) -> Result<(), sgnet_io::Error> {
    std::fs::create_dir_all(dir).map_err(|source| sgnet_io::Error::Write { path: dir.to_path_buf(), source })?;
    sgnet_io::write_ply(dir.join("src_xyz.ply"), &s.src_points)?;
    sgnet_io::write_ply(dir.join("tgt_xyz.ply"), &s.ref_points)?;
    sgnet_io::write_transform(dir.join("gt.txt"), &s.transform.to_rows(), sgnet_io::TransformFormat::Text)?;
    let md = format!(
        "# {}\n\nPair written by `sgnet synth` ({note}).\n\n- SOURCE cloud: `src_xyz.ply` ({} points)\n- TARGET cloud: `tgt_xyz.ply` ({} points)\n- `gt.txt`: 4x4 row-major T mapping SOURCE into the TARGET frame (exact: both clouds come from known poses).\n",
        s.name,
        s.src_points.len(),
        s.ref_points.len()
    );
    sgnet_io::write_atomic(&dir.join("SOURCE.md"), md.as_bytes())
}

/// Synthetic pairs drawn on the fly: step n gets the pair generated from (seed, n), so every step
/// sees a new scene and a resumed run sees the same ones. `epoch_len` only sets the schedule.
pub struct SynthSource {
    pub kind: SceneKind,
    pub seed: u64,
    pub epoch_len: usize,
    pub overlap: (f64, f64),
}

impl crate::trainer::PairSource for SynthSource {
    fn len(&self) -> usize {
        self.epoch_len
    }
    fn get(&self, i: usize) -> Result<Sample, crate::trainer::TrainError> {
        let mut rng = crate::trainer::step_rng(self.seed ^ 0x5EED_5EED, i);
        loop {
            if let Some(mut s) = synth_pair(self.kind, &mut rng, self.overlap.0, self.overlap.1) {
                s.name = format!("synth_{:?}_{}_{i}", self.kind, self.seed).to_lowercase();
                return Ok(s);
            }
        }
    }
    fn item_of_step(&self, iter: usize) -> usize {
        iter
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairs_have_exact_ground_truth() {
        for (kind, seed) in [(SceneKind::Indoor, 1u64), (SceneKind::Outdoor, 2)] {
            let mut rng = Rng(seed);
            let s = synth_pair(kind, &mut rng, 0.1, 0.95).expect("a pair in range");
            let r = if kind == SceneKind::Indoor { 0.05 } else { 0.3 };
            let at_gt = overlap(&s.src_points, &s.ref_points, &s.transform, r);
            let at_inv = overlap(&s.src_points, &s.ref_points, &s.transform.inverse(), r);
            let at_id = overlap(&s.src_points, &s.ref_points, &Rigid::identity(), r);
            eprintln!(
                "{kind:?}: {} / {} points, overlap at GT {at_gt:.3}, inverse {at_inv:.3}, identity {at_id:.3}",
                s.src_points.len(),
                s.ref_points.len()
            );
            assert!(at_gt >= 0.1 && at_gt > 3.0 * at_inv.max(0.01), "{kind:?}: GT {at_gt} inverse {at_inv}");
        }
    }
    #[test]
    fn on_the_fly_pairs_are_new_each_step_and_reproducible() {
        use crate::trainer::PairSource;
        let src = SynthSource { kind: SceneKind::Indoor, seed: 9, epoch_len: 10, overlap: (0.2, 0.9) };
        let (a, b, a2) =
            (src.get(src.item_of_step(3)).unwrap(), src.get(src.item_of_step(13)).unwrap(), src.get(3).unwrap());
        assert_ne!(a.ref_points.len() + a.src_points.len(), b.ref_points.len() + b.src_points.len());
        assert_eq!(a.ref_points, a2.ref_points);
        assert!(overlap(&a.src_points, &a.ref_points, &a.transform, 0.05) >= 0.2);
    }
}
