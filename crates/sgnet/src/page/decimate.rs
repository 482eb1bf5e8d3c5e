//! Point budget of a page (issue 30 §1): one point per occupied voxel, the voxel grown until the
//! cloud fits its share of the budget; then 16-bit quantisation over the cloud's bounds.

use std::collections::HashSet;

/// Beyond this many points per point of the budget a cloud is thinned by a stride first.
const PRE_STRIDE: usize = 8;

/// Keeps at most `budget` points: the first point of each occupied voxel, the voxel grown until
/// the count fits (a stride when the cloud is one voxel thick in every direction).
pub fn decimate(points: &[[f32; 3]], budget: usize) -> Vec<[f32; 3]> {
    if points.len() <= budget {
        return points.to_vec();
    }
    if budget == 0 {
        return Vec::new();
    }
    // a huge cloud (a map of many millions) is first thinned by a stride: the voxel search then
    // costs time and memory in the budget, not in the cloud's size
    let thinned;
    let points = if points.len() > PRE_STRIDE * budget {
        thinned = stride(points, PRE_STRIDE * budget);
        &thinned[..]
    } else {
        points
    };
    let (lo, hi) = bounds(points);
    let extent: f64 = (0..3).map(|d| (hi[d] - lo[d]) as f64).fold(0.0, f64::max);
    if extent <= 0.0 {
        return stride(points, budget);
    }
    // a scanned surface: occupied voxels ∝ 1/v², so start from the area the bounds suggest
    let mut voxel = extent / (budget as f64).sqrt();
    for _ in 0..24 {
        let kept = first_per_voxel(points, lo, voxel);
        if kept.len() <= budget {
            return kept;
        }
        voxel *= (kept.len() as f64 / budget as f64).sqrt().max(1.05);
    }
    stride(points, budget)
}

fn first_per_voxel(points: &[[f32; 3]], lo: [f32; 3], voxel: f64) -> Vec<[f32; 3]> {
    let inv = 1.0 / voxel;
    let mut seen = HashSet::with_capacity(points.len() / 4);
    points
        .iter()
        .filter(|p| {
            let k = [0, 1, 2].map(|d| ((p[d] - lo[d]) as f64 * inv) as i64);
            seen.insert(k)
        })
        .copied()
        .collect()
}

fn stride(points: &[[f32; 3]], budget: usize) -> Vec<[f32; 3]> {
    let step = points.len().div_ceil(budget);
    points.iter().step_by(step).copied().collect()
}

/// Axis-aligned bounds (min, max).
pub fn bounds(points: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in points {
        for d in 0..3 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    (lo, hi)
}

/// Points as little-endian u16 triples: `p = origin + q · step` (error ≤ step/2 per axis).
pub struct Quantised {
    pub origin: [f32; 3],
    pub step: [f32; 3],
    pub bytes: Vec<u8>,
}

pub fn quantise(points: &[[f32; 3]]) -> Quantised {
    let (lo, hi) = bounds(points);
    let step = [0, 1, 2].map(|d| ((hi[d] - lo[d]) / 65535.0).max(f32::MIN_POSITIVE));
    let mut bytes = Vec::with_capacity(points.len() * 6);
    for p in points {
        for d in 0..3 {
            let q = ((p[d] - lo[d]) / step[d]).round().clamp(0.0, 65535.0) as u16;
            bytes.extend_from_slice(&q.to_le_bytes());
        }
    }
    Quantised { origin: lo, step, bytes }
}

/// Points as little-endian f32 triples.
pub fn float_bytes(points: &[[f32; 3]]) -> Vec<u8> {
    points.iter().flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes())).collect()
}
