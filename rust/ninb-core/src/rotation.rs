//! Rotation conversions on glam's `DQuat` / `DMat3` / `EulerRot`, plus what
//! glam does not have: the 6D representation and the conventions below.
//!
//! Conventions (shared with `ninb.rotations`):
//! - quaternions are `[x, y, z, w]` (scalar last, glam's order) and unit
//!   length; a zero or non-finite quaternion normalises to the identity;
//! - rotation matrices act on column vectors (`v' = R v`) and are stored
//!   row-major, `[R00, R01, R02, R10, ..., R22]` (glam stores columns);
//! - the 6D representation is the FIRST TWO ROWS of the matrix, row-major
//!   `[R00, R01, R02, R10, R11, R12]` (PyTorch3D / NeMF); 6D -> matrix runs
//!   Gram-Schmidt on the two rows and takes their cross product as row 3;
//! - Euler angles are in degrees, BVH sense: order `"ZXY"` means
//!   `R = Rz(a0) * Rx(a1) * Ry(a2)` (intrinsic; scipy's uppercase orders,
//!   glam's `EulerRot::ZXY`).
//!
//! All arithmetic is `f64`; the batched entry point [`rot_batch`] reads and
//! writes any [`Real`] (`f32` or `f64`).

use glam::{DMat3, DQuat, DVec3, DVec4, EulerRot};
use rayon::prelude::*;

use crate::error::{CoreError, Result};
use crate::threads;

/// A floating-point element type the kernels accept (`f32`, `f64`).
pub trait Real: Copy + Send + Sync + 'static {
    fn to_f64(self) -> f64;
    fn from_f64(v: f64) -> Self;
}
impl Real for f32 {
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v as f32
    }
}
impl Real for f64 {
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v
    }
}

/// `[x, y, z, w]`.
pub type Quat = [f64; 4];
/// Row-major 3x3.
pub type Mat3 = [f64; 9];
pub type Vec3 = [f64; 3];

/// The quaternion in `s[..4]` (`[x, y, z, w]`), as f64.
#[inline(always)]
pub fn quat_at<T: Real>(s: &[T]) -> DQuat {
    DQuat::from_xyzw(s[0].to_f64(), s[1].to_f64(), s[2].to_f64(), s[3].to_f64())
}

/// `q / |q|`; a zero or non-finite quaternion maps to the identity.
#[inline(always)]
pub fn unit(q: DQuat) -> DQuat {
    DVec4::from(q).try_normalize().map_or(DQuat::IDENTITY, DQuat::from_vec4)
}

/// Rotation matrix of a possibly unnormalised quaternion: `R(q / |q|)`.
#[inline(always)]
pub fn matrix(q: DQuat) -> DMat3 {
    DMat3::from_quat(unit(q))
}

/// Unit quaternion of a rotation matrix, `w >= 0`.
pub fn quat_of_matrix(m: &DMat3) -> DQuat {
    let q = unit(DQuat::from_mat3(m));
    if q.w < 0.0 {
        -q
    } else {
        q
    }
}

/// A row-major 9-array as a glam matrix.
#[inline(always)]
pub fn from_rows(m: &Mat3) -> DMat3 {
    DMat3::from_cols_array(m).transpose()
}

/// A glam matrix as a row-major 9-array.
#[inline(always)]
pub fn to_rows(m: &DMat3) -> Mat3 {
    m.transpose().to_cols_array()
}

/// 6D (first two rows) -> matrix by Gram-Schmidt; row 3 = row1 x row2.
/// Degenerate rows (zero or parallel) give the identity.
pub fn sixd_to_matrix(d: &[f64; 6]) -> DMat3 {
    let a1 = DVec3::new(d[0], d[1], d[2]);
    let a2 = DVec3::new(d[3], d[4], d[5]);
    let Some(b1) = a1.try_normalize() else {
        return DMat3::IDENTITY;
    };
    let Some(b2) = (a2 - b1 * b1.dot(a2)).try_normalize() else {
        return DMat3::IDENTITY;
    };
    // rows b1, b2, b3 are the columns of the transpose
    DMat3::from_cols(b1, b2, b1.cross(b2)).transpose()
}

/// Axis-angle (rotation vector, radians) -> unit quaternion.
pub fn axis_angle_to_quat(v: &Vec3) -> Quat {
    DQuat::from_scaled_axis(DVec3::from_array(*v)).to_array()
}

/// Unit quaternion -> rotation vector (radians), angle in `[0, pi]`.
pub fn quat_to_axis_angle(q: &Quat) -> Vec3 {
    let q = unit(DQuat::from_array(*q));
    let q = if q.w < 0.0 { -q } else { q };
    let s = q.xyz().length();
    // angle / sin(angle / 2); below 1e-8 its limit 2 / w (glam's
    // `to_scaled_axis` returns zero there, losing the first-order term)
    let k = if s < 1e-8 { 2.0 / q.w } else { 2.0 * s.atan2(q.w) / s };
    (q.xyz() * k).to_array()
}

/// A validated Euler order (one of glam's six intrinsic three-axis orders).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EulerOrder(pub EulerRot);

impl EulerOrder {
    /// Parses one of `XYZ XZY YXZ YZX ZXY ZYX` (case-insensitive); `arg`
    /// names the argument in the error.
    pub fn parse(arg: &str, s: &str) -> Result<Self> {
        let axis = |c: u8| match c {
            b'X' | b'x' => Some(0),
            b'Y' | b'y' => Some(1),
            b'Z' | b'z' => Some(2),
            _ => None,
        };
        let axes = match s.as_bytes() {
            &[a, b, c] => axis(a).zip(axis(b)).zip(axis(c)).map(|((a, b), c)| [a, b, c]),
            _ => None,
        };
        axes.and_then(Self::from_axes).ok_or_else(|| {
            CoreError::Value(arg.to_string(), format!("expected one of XYZ XZY YXZ YZX ZXY ZYX, got {s:?}"))
        })
    }

    /// The order of rotations about axes `[i, j, k]` (0 = X, 1 = Y, 2 = Z),
    /// `R = R_i R_j R_k`; `None` unless the three axes differ.
    pub fn from_axes(axes: [usize; 3]) -> Option<Self> {
        let rot = match axes {
            [0, 1, 2] => EulerRot::XYZ,
            [0, 2, 1] => EulerRot::XZY,
            [1, 0, 2] => EulerRot::YXZ,
            [1, 2, 0] => EulerRot::YZX,
            [2, 0, 1] => EulerRot::ZXY,
            [2, 1, 0] => EulerRot::ZYX,
            _ => return None,
        };
        Some(EulerOrder(rot))
    }
}

/// Euler angles (degrees) -> unit quaternion `q_i(a0) * q_j(a1) * q_k(a2)`.
pub fn euler_to_quat(deg: &Vec3, order: EulerOrder) -> Quat {
    DQuat::from_euler(order.0, deg[0].to_radians(), deg[1].to_radians(), deg[2].to_radians()).to_array()
}

/// Quaternion -> Euler angles (degrees), middle angle in `[-90, 90]`; at
/// gimbal lock the third angle is 0.
pub fn quat_to_euler(q: &Quat, order: EulerOrder) -> Vec3 {
    let (a, b, c) = unit(DQuat::from_array(*q)).to_euler(order.0);
    [a.to_degrees(), b.to_degrees(), c.to_degrees()]
}

/// Inverse `conj(q) / |q|^2` (the conjugate for unit input); zero -> identity.
pub fn quat_inverse(q: &Quat) -> Quat {
    let q = DQuat::from_array(*q);
    let s = q.length_squared();
    if s > 0.0 {
        (q.conjugate() / s).to_array()
    } else {
        DQuat::IDENTITY.to_array()
    }
}

/// A batched rotation conversion, selected by name (see [`RotOp::parse`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RotOp {
    QuatNormalize,
    QuatInverse,
    QuatToMatrix,
    MatrixToQuat,
    QuatTo6d,
    SixdToQuat,
    MatrixTo6d,
    SixdToMatrix,
    AxisAngleToQuat,
    QuatToAxisAngle,
    EulerToQuat(EulerOrder),
    QuatToEuler(EulerOrder),
}

impl RotOp {
    pub fn parse(name: &str, order: Option<&str>) -> Result<Self> {
        let ord = || EulerOrder::parse("order", order.unwrap_or(""));
        Ok(match name {
            "quat_normalize" => RotOp::QuatNormalize,
            "quat_inverse" => RotOp::QuatInverse,
            "quat_to_matrix" => RotOp::QuatToMatrix,
            "matrix_to_quat" => RotOp::MatrixToQuat,
            "quat_to_6d" => RotOp::QuatTo6d,
            "sixd_to_quat" => RotOp::SixdToQuat,
            "matrix_to_6d" => RotOp::MatrixTo6d,
            "sixd_to_matrix" => RotOp::SixdToMatrix,
            "axis_angle_to_quat" => RotOp::AxisAngleToQuat,
            "quat_to_axis_angle" => RotOp::QuatToAxisAngle,
            "euler_to_quat" => RotOp::EulerToQuat(ord()?),
            "quat_to_euler" => RotOp::QuatToEuler(ord()?),
            _ => return Err(CoreError::Value("op".into(), format!("unknown rotation op {name:?}"))),
        })
    }

    /// (input width, output width) per element.
    pub fn widths(&self) -> (usize, usize) {
        use RotOp::*;
        match self {
            QuatNormalize | QuatInverse => (4, 4),
            QuatToMatrix => (4, 9),
            MatrixToQuat => (9, 4),
            QuatTo6d => (4, 6),
            SixdToQuat => (6, 4),
            MatrixTo6d => (9, 6),
            SixdToMatrix => (6, 9),
            AxisAngleToQuat | EulerToQuat(_) => (3, 4),
            QuatToAxisAngle | QuatToEuler(_) => (4, 3),
        }
    }

    /// One element: `x` holds the input width, `out` the output width.
    fn apply(&self, x: &[f64], out: &mut [f64]) {
        use RotOp::*;
        let q = || DQuat::from_slice(x);
        let v3 = || [x[0], x[1], x[2]];
        let m9 = || from_rows(&std::array::from_fn(|i| x[i]));
        let d6 = || std::array::from_fn(|i| x[i]);
        match self {
            QuatNormalize => out.copy_from_slice(&unit(q()).to_array()),
            QuatInverse => out.copy_from_slice(&quat_inverse(&q().to_array())),
            QuatToMatrix => out.copy_from_slice(&to_rows(&matrix(q()))),
            MatrixToQuat => out.copy_from_slice(&quat_of_matrix(&m9()).to_array()),
            QuatTo6d => out.copy_from_slice(&to_rows(&matrix(q()))[..6]),
            SixdToQuat => out.copy_from_slice(&quat_of_matrix(&sixd_to_matrix(&d6())).to_array()),
            MatrixTo6d => out.copy_from_slice(&x[..6]),
            SixdToMatrix => out.copy_from_slice(&to_rows(&sixd_to_matrix(&d6()))),
            AxisAngleToQuat => out.copy_from_slice(&axis_angle_to_quat(&v3())),
            QuatToAxisAngle => out.copy_from_slice(&quat_to_axis_angle(&q().to_array())),
            EulerToQuat(o) => out.copy_from_slice(&euler_to_quat(&v3(), *o)),
            QuatToEuler(o) => out.copy_from_slice(&quat_to_euler(&q().to_array(), *o)),
        }
    }
}

/// Applies `op` to every element of `input` (length `n * in_width`),
/// writing `n * out_width` values into `out`.
pub fn rot_batch<T: Real>(op: RotOp, input: &[T], out: &mut [T]) -> Result<()> {
    let (wi, wo) = op.widths();
    if input.len() % wi != 0 || out.len() % wo != 0 || out.len() / wo != input.len() / wi {
        return Err(CoreError::Shape(
            "x".into(),
            format!("length {} is not a multiple of {wi} or does not match the output", input.len()),
        ));
    }
    out.par_chunks_mut(wo)
        .zip(input.par_chunks(wi))
        .with_min_len(threads::min_len(input.len(), 256))
        .for_each(|(o, i)| {
            let mut xi = [0.0f64; 9];
            let mut xo = [0.0f64; 9];
            for (d, s) in xi.iter_mut().zip(i) {
                *d = s.to_f64();
            }
            op.apply(&xi[..wi], &mut xo[..wo]);
            for (d, s) in o.iter_mut().zip(&xo) {
                *d = T::from_f64(*s);
            }
        });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol)
    }
    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64) / ((1u64 << 53) as f64) * 2.0 - 1.0
    }
    fn rand_quat(seed: &mut u64) -> DQuat {
        unit(DQuat::from_xyzw(lcg(seed), lcg(seed), lcg(seed), lcg(seed)))
    }
    fn axis_quat(axis: usize, rad: f64) -> Quat {
        let (s, c) = (0.5 * rad).sin_cos();
        let mut q = [0.0, 0.0, 0.0, c];
        q[axis] = s;
        q
    }

    #[test]
    fn row_major_matrix_acts_on_column_vectors() {
        // 90 deg about z: x -> y; the stored rows are R's rows
        let m = to_rows(&matrix(DQuat::from_array(axis_quat(2, std::f64::consts::FRAC_PI_2))));
        assert!(close(&m, &[0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0], 1e-15));
        assert_eq!(to_rows(&from_rows(&m)), m);
    }

    #[test]
    fn matrix_roundtrip_and_sixd() {
        let mut s = 2;
        for _ in 0..200 {
            let q = rand_quat(&mut s);
            let q = if q.w < 0.0 { -q } else { q };
            let m = matrix(q);
            assert!(close(&quat_of_matrix(&m).to_array(), &q.to_array(), 1e-10));
            let r = to_rows(&m);
            let d: [f64; 6] = std::array::from_fn(|i| r[i]);
            assert!(close(&to_rows(&sixd_to_matrix(&d)), &r, 1e-12));
        }
        // degenerate 6D rows give the identity
        assert_eq!(sixd_to_matrix(&[0.0; 6]), DMat3::IDENTITY);
        assert_eq!(sixd_to_matrix(&[1.0, 0.0, 0.0, 2.0, 0.0, 0.0]), DMat3::IDENTITY);
    }

    #[test]
    fn unnormalised_and_degenerate_quaternions() {
        let q = DQuat::from_xyzw(0.3, -1.2, 0.5, 2.0);
        assert!(close(&matrix(q).to_cols_array(), &matrix(unit(q)).to_cols_array(), 1e-12));
        assert_eq!(unit(DQuat::from_xyzw(0.0, 0.0, 0.0, 0.0)), DQuat::IDENTITY);
        assert_eq!(unit(DQuat::from_xyzw(f64::NAN, 0.0, 0.0, 1.0)), DQuat::IDENTITY);
        assert_eq!(quat_inverse(&[0.0; 4]), [0.0, 0.0, 0.0, 1.0]);
        let inv = quat_inverse(&[0.0, 0.0, 0.0, 2.0]);
        assert_eq!(inv, [0.0, 0.0, 0.0, 0.5]);
    }

    #[test]
    fn euler_known_values_and_roundtrip() {
        // ZXY = Rz(a0) Rx(a1) Ry(a2): the product of the single-axis quaternions
        let mut s = 3;
        for (name, axes) in [("XYZ", [0, 1, 2]), ("XZY", [0, 2, 1]), ("YXZ", [1, 0, 2]), ("YZX", [1, 2, 0]), ("ZXY", [2, 0, 1]), ("ZYX", [2, 1, 0])] {
            let o = EulerOrder::parse("order", name).unwrap();
            let deg: Vec3 = [40.0, -25.0, 70.0];
            let q = |k: usize| DQuat::from_array(axis_quat(axes[k], deg[k].to_radians()));
            let want = q(0) * q(1) * q(2);
            let got = euler_to_quat(&deg, o);
            assert!(DQuat::from_array(got).dot(want).abs() > 1.0 - 1e-14, "{name}");
            assert!(close(&quat_to_euler(&got, o), &deg, 1e-10), "{name}");
            for _ in 0..50 {
                let q = rand_quat(&mut s).to_array();
                let q2 = euler_to_quat(&quat_to_euler(&q, o), o);
                assert!(DQuat::from_array(q).dot(DQuat::from_array(q2)).abs() > 1.0 - 1e-10, "{name}");
            }
            // gimbal lock: the third angle is 0 and the rotation is kept
            let q = euler_to_quat(&[30.0, 90.0, 10.0], o);
            let e = quat_to_euler(&q, o);
            assert_eq!(e[2], 0.0, "{name}");
            assert!(DQuat::from_array(q).dot(DQuat::from_array(euler_to_quat(&e, o))).abs() > 1.0 - 1e-8, "gimbal {name}");
        }
        assert!(EulerOrder::parse("order", "zxy").is_ok());
        assert!(matches!(EulerOrder::parse("order", "XXY"), Err(CoreError::Value(a, _)) if a == "order"));
    }

    #[test]
    fn axis_angle_roundtrip() {
        let mut s = 4;
        for _ in 0..100 {
            let q = rand_quat(&mut s).to_array();
            let v = quat_to_axis_angle(&q);
            assert!(DVec3::from_array(v).length() <= std::f64::consts::PI + 1e-12);
            assert!(DQuat::from_array(axis_angle_to_quat(&v)).dot(DQuat::from_array(q)).abs() > 1.0 - 1e-12);
        }
        assert_eq!(axis_angle_to_quat(&[0.0; 3]), [0.0, 0.0, 0.0, 1.0]);
        // tiny angles keep their first-order term
        let v = quat_to_axis_angle(&axis_angle_to_quat(&[1e-10, 0.0, 0.0]));
        assert!((v[0] - 1e-10).abs() < 1e-24);
    }

    #[test]
    fn batch_f32() {
        let x: Vec<f32> = vec![0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 3.0, 0.0];
        let mut out = vec![0f32; 8];
        rot_batch(RotOp::QuatNormalize, &x, &mut out).unwrap();
        assert_eq!(out, vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0]);
        assert!(rot_batch(RotOp::QuatNormalize, &x[..7], &mut out).is_err());
        // a batch above the parallel threshold: every element as computed alone
        let n = threads::PAR_MIN_VALUES / 4;
        let mut s = 9;
        let q: Vec<f64> = (0..n * 4).map(|_| lcg(&mut s)).collect();
        let mut m = vec![0.0; n * 6];
        rot_batch(RotOp::QuatTo6d, &q, &mut m).unwrap();
        for i in (0..n).step_by(997) {
            let mut one = [0.0; 6];
            rot_batch(RotOp::QuatTo6d, &q[i * 4..i * 4 + 4], &mut one).unwrap();
            assert_eq!(&m[i * 6..i * 6 + 6], &one);
        }
    }
}
