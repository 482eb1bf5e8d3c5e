//! Free space seen from a scan's origin (issue 28 §3): a single-view scan (a depth camera frame, a
//! LiDAR sweep, a fragment fused along a short camera path) is stored in its sensor's frame, so
//! every ray from the origin to a point crossed empty space. A pose that puts the other cloud's
//! surfaces in that space is contradicted by the scan itself, whatever its overlap score. The rays
//! are binned on a sphere about the origin (1° pixels); each pixel keeps its nearest return.

use std::collections::HashMap;

/// Angular size of a pixel (radians): 1°.
const PIXEL: f64 = std::f64::consts::PI / 180.0;

/// The nearest return of each pixel of a cloud seen from its origin.
#[derive(Debug, Clone)]
pub struct RangeImage {
    near: HashMap<(i32, i32), f32>,
    /// Share of the cloud's own points behind a nearer return of their pixel by more than the
    /// margin: ~0 for one view from the origin, large when the origin is no sensor (a scene in
    /// world coordinates, a cloud moved after capture) or the cloud was fused from many views.
    pub self_occlusion: f64,
}

fn pixel(p: &[f32; 3]) -> Option<((i32, i32), f32)> {
    let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
    let r = (x * x + y * y + z * z).sqrt();
    if !(r > 0.0 && r.is_finite()) {
        return None;
    }
    let theta = (z / r).clamp(-1.0, 1.0).acos();
    let phi = y.atan2(x) + std::f64::consts::PI;
    Some((((theta / PIXEL) as i32, (phi / PIXEL) as i32), r as f32))
}

impl RangeImage {
    /// The image of `cloud`; `margin` is the depth by which a point must lie behind its pixel's
    /// nearest return to count as hidden. None for a cloud with no point off the origin.
    pub fn new(cloud: &[[f32; 3]], margin: f32) -> Option<Self> {
        let px: Vec<((i32, i32), f32)> = cloud.iter().filter_map(pixel).collect();
        if px.is_empty() {
            return None;
        }
        let mut near: HashMap<(i32, i32), f32> = HashMap::with_capacity(px.len());
        for &(k, r) in &px {
            let e = near.entry(k).or_insert(r);
            *e = e.min(r);
        }
        let hidden = px.iter().filter(|(k, r)| *r > near[k] + margin).count();
        Some(RangeImage { near, self_occlusion: hidden as f64 / px.len() as f64 })
    }

    /// Pixels with a return.
    pub fn pixels(&self) -> usize {
        self.near.len()
    }

    /// (points that fall in a pixel with a return, those of them nearer than that return by more
    /// than `margin`: in space the sensor saw through).
    pub fn free_space_hits(&self, points: &[[f32; 3]], margin: f32) -> (usize, usize) {
        points.iter().filter_map(pixel).fold((0, 0), |(seen, inside), (k, r)| match self.near.get(&k) {
            Some(&n) => (seen + 1, inside + (r < n - margin) as usize),
            None => (seen, inside),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A wall 2 m in front of the origin, seen by it.
    fn wall() -> Vec<[f32; 3]> {
        (0..60).flat_map(|i| (0..60).map(move |j| [i as f32 * 0.02 - 0.6, j as f32 * 0.02 - 0.6, 2.0])).collect()
    }

    #[test]
    fn a_view_is_unoccluded_and_points_before_it_are_in_free_space() {
        let w = wall();
        let img = RangeImage::new(&w, 0.1).unwrap();
        assert_eq!(img.self_occlusion, 0.0);
        // the same wall 1 m nearer lies in the seen-through space, 1 m behind it does not
        let nearer: Vec<[f32; 3]> = w.iter().map(|p| [p[0] * 0.5, p[1] * 0.5, 1.0]).collect();
        let behind: Vec<[f32; 3]> = w.iter().map(|p| [p[0] * 1.5, p[1] * 1.5, 3.0]).collect();
        let (seen, inside) = img.free_space_hits(&nearer, 0.1);
        assert!(seen > 3000 && inside == seen, "{seen} {inside}");
        let (seen, inside) = img.free_space_hits(&behind, 0.1);
        assert!(seen > 3000 && inside == 0, "{seen} {inside}");
        // a second wall behind the first, in the same pixels: the cloud is no single view
        let two: Vec<[f32; 3]> = w.iter().copied().chain(behind).collect();
        assert!((RangeImage::new(&two, 0.1).unwrap().self_occlusion - 0.5).abs() < 0.05);
        assert!(RangeImage::new(&[[0.0; 3]], 0.1).is_none());
    }
}
