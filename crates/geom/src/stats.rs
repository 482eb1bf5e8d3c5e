//! Cloud statistics for reports and auto-scaling: bounds and the typical point spacing.

use crate::neighbors::CloudIndex;

/// Median nearest-neighbour distance over an evenly spaced sample of up to `max_samples` points
/// (the cloud's point spacing; a 3DMatch fragment gives ≈ 2.5 cm). `None` for fewer than 2 points.
pub fn estimate_spacing(points: &[[f32; 3]], max_samples: usize) -> Option<f32> {
    if points.len() < 2 {
        return None;
    }
    let index = CloudIndex::new(points);
    let step = (points.len() / max_samples.max(1)).max(1);
    let mut d: Vec<f32> =
        points.iter().step_by(step).filter_map(|p| index.nearest_k(p, 2).get(1).map(|&(d2, _)| d2.sqrt())).collect();
    if d.is_empty() {
        return None;
    }
    d.sort_unstable_by(f32::total_cmp);
    Some(d[d.len() / 2])
}

/// Axis-aligned bounds (min, max).
pub fn bounds(points: &[[f32; 3]]) -> Option<([f32; 3], [f32; 3])> {
    let first = *points.first()?;
    Some(points.iter().fold((first, first), |(mut lo, mut hi), p| {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
        (lo, hi)
    }))
}

#[cfg(test)]
mod tests {
    #[test]
    fn spacing_of_a_grid() {
        let pts: Vec<[f32; 3]> = (0..400).map(|i| [(i % 20) as f32 * 0.025, (i / 20) as f32 * 0.025, 0.0]).collect();
        let s = super::estimate_spacing(&pts, 1000).unwrap();
        assert!((s - 0.025).abs() < 1e-6, "{s}");
    }
}
