//! Rigid transforms T = [R | t] mapping src coordinates into the ref frame (SPEC §0), stored in f64
//! and applied to f32 points.

use nalgebra::{Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

/// An f32 point as an f64 vector, the precision poses and their sums are computed in.
pub fn point_f64(p: &[f32; 3]) -> Vector3<f64> {
    Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// The mean of `points` in f64 (the origin for none), summed in order.
pub fn centroid(points: &[[f32; 3]]) -> Vector3<f64> {
    points.iter().fold(Vector3::zeros(), |a, p| a + point_f64(p)) / points.len().max(1) as f64
}

impl Default for Rigid {
    fn default() -> Self {
        Rigid::identity()
    }
}

impl Rigid {
    pub fn identity() -> Self {
        Rigid { rotation: Matrix3::identity(), translation: Vector3::zeros() }
    }

    pub fn new(rotation: Matrix3<f64>, translation: Vector3<f64>) -> Self {
        Rigid { rotation, translation }
    }

    /// From a row-major 4×4 (the upper 3×4 is used).
    pub fn from_rows(m: &[[f64; 4]; 4]) -> Self {
        Rigid {
            rotation: Matrix3::new(m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2]),
            translation: Vector3::new(m[0][3], m[1][3], m[2][3]),
        }
    }

    pub fn to_rows(&self) -> [[f64; 4]; 4] {
        let r = &self.rotation;
        let t = &self.translation;
        [
            [r[(0, 0)], r[(0, 1)], r[(0, 2)], t[0]],
            [r[(1, 0)], r[(1, 1)], r[(1, 2)], t[1]],
            [r[(2, 0)], r[(2, 1)], r[(2, 2)], t[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    pub fn to_matrix4(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rotation);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// Rotation by `angle` radians about `axis`, then translation.
    pub fn from_axis_angle(axis: Vector3<f64>, angle: f64, translation: Vector3<f64>) -> Self {
        let r = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle);
        Rigid { rotation: *r.matrix(), translation }
    }

    /// The nearest proper rotation (SVD projection onto SO(3)); ground-truth files such as
    /// 3DMatch's gt.log are orthonormal only to ~1e-4, which alone reads as ~1° of RRE.
    pub fn orthonormalized(&self) -> Rigid {
        let svd = self.rotation.svd(true, true);
        let (Some(u), Some(vt)) = (svd.u, svd.v_t) else { return *self };
        let d = (u * vt).determinant();
        let fix = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, if d < 0.0 { -1.0 } else { 1.0 }));
        Rigid { rotation: u * fix * vt, translation: self.translation }
    }

    /// self ∘ other: apply `other` first.
    pub fn compose(&self, other: &Rigid) -> Rigid {
        Rigid {
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation + self.translation,
        }
    }

    pub fn inverse(&self) -> Rigid {
        let rt = self.rotation.transpose();
        Rigid { rotation: rt, translation: -(rt * self.translation) }
    }

    pub fn apply(&self, p: &[f32; 3]) -> [f32; 3] {
        let v = self.rotation * Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) + self.translation;
        [v[0] as f32, v[1] as f32, v[2] as f32]
    }

    pub fn apply_all(&self, points: &[[f32; 3]]) -> Vec<[f32; 3]> {
        points.iter().map(|p| self.apply(p)).collect()
    }

    /// Unit quaternion of the rotation (re-orthonormalised).
    pub fn quaternion(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_matrix(&self.rotation)
    }

    pub fn translation_of(t: Vector3<f64>) -> Translation3<f64> {
        Translation3::from(t)
    }
}
