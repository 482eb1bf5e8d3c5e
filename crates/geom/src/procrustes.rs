//! Weighted Procrustes / Kabsch (SPEC §7, GeoTransformer `weighted_procrustes`, PointDSC's weighted
//! SVD): negative weights zeroed, ŵ = w / (Σw + ε), centroids Σŵx, H = Σŵ (x_s − c_s)(x_r − c_r)ᵀ,
//! R = V·diag(1, 1, sign det(V Uᵀ))·Uᵀ, t = c_r − R c_s. Computed in f64 (the reference's f32 agrees to
//! ~1e-6); det = 0 takes sign +1 instead of the reference's degenerate 0.

use crate::rigid::Rigid;
use nalgebra::{Matrix3, Vector3};

/// ε of the reference.
pub const PROCRUSTES_EPS: f64 = 1e-5;

/// The rigid transform that best maps `src` onto `ref_` under weights (`None` = all ones).
pub fn weighted_procrustes(src: &[[f32; 3]], ref_: &[[f32; 3]], weights: Option<&[f32]>) -> Rigid {
    assert_eq!(src.len(), ref_.len(), "Procrustes needs paired points");
    let n = src.len();
    let w: Vec<f64> = match weights {
        Some(w) => {
            assert_eq!(w.len(), n);
            w.iter().map(|&x| if x < 0.0 { 0.0 } else { x as f64 }).collect()
        }
        None => vec![1.0; n],
    };
    let total: f64 = w.iter().sum::<f64>() + PROCRUSTES_EPS;
    let v = crate::rigid::point_f64;
    let mut cs = Vector3::zeros();
    let mut cr = Vector3::zeros();
    for i in 0..n {
        let wi = w[i] / total;
        cs += v(&src[i]) * wi;
        cr += v(&ref_[i]) * wi;
    }
    let mut h = Matrix3::zeros();
    for i in 0..n {
        let wi = w[i] / total;
        h += (v(&src[i]) - cs) * ((v(&ref_[i]) - cr) * wi).transpose();
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Rigid::identity();
    };
    let vm = vt.transpose();
    let d = (vm * u.transpose()).determinant();
    let s = if d < 0.0 { -1.0 } else { 1.0 };
    let r = vm * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, s)) * u.transpose();
    let t = cr - r * cs;
    Rigid::new(r, t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_rotation_and_ignores_negative_weights() {
        let t = Rigid::from_axis_angle(Vector3::new(1.0, 2.0, 3.0), 0.7, Vector3::new(0.3, -1.0, 2.0));
        let src: Vec<[f32; 3]> = (0..20).map(|i| [(i as f32).sin(), (i as f32 * 0.3).cos(), i as f32 * 0.1]).collect();
        let mut ref_ = t.apply_all(&src);
        ref_[0] = [100.0, 100.0, 100.0]; // outlier with negative weight
        let mut w = vec![1.0f32; 20];
        w[0] = -5.0;
        let est = weighted_procrustes(&src, &ref_, Some(&w));
        assert!((est.rotation - t.rotation).abs().max() < 1e-5);
        assert!((est.translation - t.translation).abs().max() < 1e-5);
    }
}
