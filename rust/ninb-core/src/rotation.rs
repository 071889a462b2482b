//! Rotation kernels: quaternions, matrices, 6D, axis-angle, Euler angles.
//!
//! Conventions (shared with `ninb.rotations`):
//! - quaternions are `[x, y, z, w]` (scalar last) and unit length;
//! - rotation matrices act on column vectors (`v' = R v`) and are stored
//!   row-major, `[R00, R01, R02, R10, ..., R22]`;
//! - the 6D representation is the FIRST TWO ROWS of the matrix, row-major
//!   `[R00, R01, R02, R10, R11, R12]` (PyTorch3D / NeMF); 6D -> matrix runs
//!   Gram-Schmidt on the two rows and takes their cross product as row 3;
//! - Euler angles are in degrees, BVH sense: order `"ZXY"` means
//!   `R = Rz(a0) * Rx(a1) * Ry(a2)` (intrinsic; scipy uppercase orders).
//!
//! All arithmetic is `f64`; the batched entry points read and write any
//! [`Real`] (`f32` or `f64`) and run in parallel with rayon.
// Index loops mirror the math (rows, columns, xyz) more clearly than iterators.
#![allow(clippy::needless_range_loop)]

use crate::error::{CoreError, Result};
use rayon::prelude::*;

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

pub type Quat = [f64; 4];
pub type Mat3 = [f64; 9];
pub type Vec3 = [f64; 3];

pub const QUAT_IDENTITY: Quat = [0.0, 0.0, 0.0, 1.0];
pub const MAT3_IDENTITY: Mat3 = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];

/// Hamilton product `a * b` (apply `b` first, then `a`).
#[inline(always)]
pub fn quat_mul(a: &Quat, b: &Quat) -> Quat {
    let [ax, ay, az, aw] = *a;
    let [bx, by, bz, bw] = *b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

#[inline(always)]
pub fn quat_conj(q: &Quat) -> Quat {
    [-q[0], -q[1], -q[2], q[3]]
}

#[inline(always)]
pub fn quat_dot(a: &Quat, b: &Quat) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
}

/// `q / |q|`; the zero quaternion maps to the identity.
#[inline(always)]
pub fn quat_normalize(q: &Quat) -> Quat {
    let n = quat_dot(q, q).sqrt();
    if n > 0.0 && n.is_finite() {
        [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
    } else {
        QUAT_IDENTITY
    }
}

/// Inverse `conj(q) / |q|^2` (equals the conjugate for unit input).
#[inline(always)]
pub fn quat_inverse(q: &Quat) -> Quat {
    let s = quat_dot(q, q);
    if s > 0.0 {
        [-q[0] / s, -q[1] / s, -q[2] / s, q[3] / s]
    } else {
        QUAT_IDENTITY
    }
}

/// Rotation matrix of a possibly unnormalised quaternion: `R(q / |q|)`,
/// written as `I + (2/|q|^2) K(q)` so it is smooth in `q` (the form the FK
/// backward differentiates). The zero quaternion gives the identity.
#[inline(always)]
pub fn quat_to_mat(q: &Quat) -> Mat3 {
    let [x, y, z, w] = *q;
    let s = x * x + y * y + z * z + w * w;
    if s <= 0.0 {
        return MAT3_IDENTITY;
    }
    let f = 2.0 / s;
    [
        1.0 - f * (y * y + z * z),
        f * (x * y - z * w),
        f * (x * z + y * w),
        f * (x * y + z * w),
        1.0 - f * (x * x + z * z),
        f * (y * z - x * w),
        f * (x * z - y * w),
        f * (y * z + x * w),
        1.0 - f * (x * x + y * y),
    ]
}

/// Unit quaternion of a rotation matrix (Shepperd's method), `w >= 0`.
pub fn mat_to_quat(m: &Mat3) -> Quat {
    let (m00, m01, m02) = (m[0], m[1], m[2]);
    let (m10, m11, m12) = (m[3], m[4], m[5]);
    let (m20, m21, m22) = (m[6], m[7], m[8]);
    let tr = m00 + m11 + m22;
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [(m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s]
    } else if m00 > m11 && m00 > m22 {
        let s = (1.0 + m00 - m11 - m22).sqrt() * 2.0;
        [0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s]
    } else if m11 > m22 {
        let s = (1.0 + m11 - m00 - m22).sqrt() * 2.0;
        [(m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s]
    } else {
        let s = (1.0 + m22 - m00 - m11).sqrt() * 2.0;
        [(m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s]
    };
    let q = quat_normalize(&q);
    if q[3] < 0.0 {
        [-q[0], -q[1], -q[2], -q[3]]
    } else {
        q
    }
}

#[inline(always)]
pub fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut r = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            r[i * 3 + j] = a[i * 3] * b[j] + a[i * 3 + 1] * b[3 + j] + a[i * 3 + 2] * b[6 + j];
        }
    }
    r
}

#[inline(always)]
pub fn mat_vec(a: &Mat3, v: &Vec3) -> Vec3 {
    [
        a[0] * v[0] + a[1] * v[1] + a[2] * v[2],
        a[3] * v[0] + a[4] * v[1] + a[5] * v[2],
        a[6] * v[0] + a[7] * v[1] + a[8] * v[2],
    ]
}

#[inline(always)]
fn cross(a: &Vec3, b: &Vec3) -> Vec3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// 6D (first two rows) -> matrix by Gram-Schmidt; row 3 = row1 x row2.
pub fn sixd_to_mat(d: &[f64; 6]) -> Mat3 {
    let a1 = [d[0], d[1], d[2]];
    let a2 = [d[3], d[4], d[5]];
    let n1 = (a1[0] * a1[0] + a1[1] * a1[1] + a1[2] * a1[2]).sqrt();
    if n1 <= 0.0 {
        return MAT3_IDENTITY;
    }
    let b1 = [a1[0] / n1, a1[1] / n1, a1[2] / n1];
    let p = b1[0] * a2[0] + b1[1] * a2[1] + b1[2] * a2[2];
    let u = [a2[0] - p * b1[0], a2[1] - p * b1[1], a2[2] - p * b1[2]];
    let n2 = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
    if n2 <= 0.0 {
        return MAT3_IDENTITY;
    }
    let b2 = [u[0] / n2, u[1] / n2, u[2] / n2];
    let b3 = cross(&b1, &b2);
    [b1[0], b1[1], b1[2], b2[0], b2[1], b2[2], b3[0], b3[1], b3[2]]
}

/// Axis-angle (rotation vector, radians) -> unit quaternion.
pub fn axis_angle_to_quat(v: &Vec3) -> Quat {
    let th = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let half = 0.5 * th;
    // sin(th/2)/th, with its Taylor series near 0.
    let k = if th < 1e-6 { 0.5 - th * th / 48.0 } else { half.sin() / th };
    [v[0] * k, v[1] * k, v[2] * k, half.cos()]
}

/// Unit quaternion -> rotation vector (radians), angle in `[0, pi]`.
pub fn quat_to_axis_angle(q: &Quat) -> Vec3 {
    let mut q = quat_normalize(q);
    if q[3] < 0.0 {
        q = [-q[0], -q[1], -q[2], -q[3]];
    }
    let s = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
    let th = 2.0 * s.atan2(q[3]);
    let k = if s < 1e-8 { 2.0 / q[3].max(1e-300) } else { th / s };
    [q[0] * k, q[1] * k, q[2] * k]
}

/// A validated Euler order: axis indices `[i, j, k]` (0 = X, 1 = Y, 2 = Z).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EulerOrder(pub [usize; 3]);

impl EulerOrder {
    /// Parses one of `XYZ XZY YXZ YZX ZXY ZYX` (case-insensitive).
    pub fn parse(arg: &str, s: &str) -> Result<Self> {
        let up = s.to_ascii_uppercase();
        let mut ax = [0usize; 3];
        let bytes = up.as_bytes();
        let ok = bytes.len() == 3
            && bytes.iter().enumerate().all(|(n, c)| match c {
                b'X' => {
                    ax[n] = 0;
                    true
                }
                b'Y' => {
                    ax[n] = 1;
                    true
                }
                b'Z' => {
                    ax[n] = 2;
                    true
                }
                _ => false,
            })
            && ax[0] != ax[1]
            && ax[1] != ax[2]
            && ax[0] != ax[2];
        if ok {
            Ok(EulerOrder(ax))
        } else {
            Err(CoreError::Value(
                arg.to_string(),
                format!("expected one of XYZ XZY YXZ YZX ZXY ZYX, got {s:?}"),
            ))
        }
    }
    /// +1 for an even permutation of XYZ, -1 for odd.
    fn parity(&self) -> f64 {
        let [i, j, _] = self.0;
        if (j + 3 - i) % 3 == 1 {
            1.0
        } else {
            -1.0
        }
    }
}

#[inline(always)]
fn axis_quat(axis: usize, rad: f64) -> Quat {
    let (s, c) = (0.5 * rad).sin_cos();
    let mut q = [0.0, 0.0, 0.0, c];
    q[axis] = s;
    q
}

/// Euler angles (degrees) -> quaternion: `q = q_i(a0) * q_j(a1) * q_k(a2)`.
pub fn euler_to_quat(deg: &Vec3, order: EulerOrder) -> Quat {
    let [i, j, k] = order.0;
    let qa = axis_quat(i, deg[0].to_radians());
    let qb = axis_quat(j, deg[1].to_radians());
    let qc = axis_quat(k, deg[2].to_radians());
    quat_mul(&quat_mul(&qa, &qb), &qc)
}

/// Quaternion -> Euler angles (degrees), middle angle in `[-90, 90]`. At
/// gimbal lock the third angle is set to 0.
pub fn quat_to_euler(q: &Quat, order: EulerOrder) -> Vec3 {
    let m = quat_to_mat(q);
    let r = |a: usize, b: usize| m[a * 3 + b];
    let [i, j, k] = order.0;
    let s = order.parity();
    let sb = (s * r(i, k)).clamp(-1.0, 1.0);
    let b = sb.asin();
    let (a, c);
    if sb.abs() < 1.0 - 1e-12 {
        a = (-s * r(j, k)).atan2(r(k, k));
        c = (-s * r(i, j)).atan2(r(i, i));
    } else {
        // R = R_i(a) R_j(+-90deg) with c = 0.
        a = (s * r(k, j)).atan2(r(j, j));
        c = 0.0;
    }
    [a.to_degrees(), b.to_degrees(), c.to_degrees()]
}

/// Shortest-path spherical interpolation between unit quaternions.
pub fn quat_slerp(a: &Quat, b: &Quat, u: f64) -> Quat {
    let mut b = *b;
    let mut d = quat_dot(a, &b);
    if d < 0.0 {
        b = [-b[0], -b[1], -b[2], -b[3]];
        d = -d;
    }
    if d > 0.9995 {
        let q = [
            a[0] + u * (b[0] - a[0]),
            a[1] + u * (b[1] - a[1]),
            a[2] + u * (b[2] - a[2]),
            a[3] + u * (b[3] - a[3]),
        ];
        return quat_normalize(&q);
    }
    let th = d.min(1.0).acos();
    let st = th.sin();
    let wa = ((1.0 - u) * th).sin() / st;
    let wb = (u * th).sin() / st;
    [
        wa * a[0] + wb * b[0],
        wa * a[1] + wb * b[1],
        wa * a[2] + wb * b[2],
        wa * a[3] + wb * b[3],
    ]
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

    fn apply(&self, x: &[f64], out: &mut [f64]) {
        use RotOp::*;
        let q4 = |x: &[f64]| [x[0], x[1], x[2], x[3]];
        let v3 = |x: &[f64]| [x[0], x[1], x[2]];
        let m9 = |x: &[f64]| {
            let mut m = [0.0; 9];
            m.copy_from_slice(&x[..9]);
            m
        };
        let d6 = |x: &[f64]| {
            let mut m = [0.0; 6];
            m.copy_from_slice(&x[..6]);
            m
        };
        match self {
            QuatNormalize => out.copy_from_slice(&quat_normalize(&q4(x))),
            QuatInverse => out.copy_from_slice(&quat_inverse(&q4(x))),
            QuatToMatrix => out.copy_from_slice(&quat_to_mat(&q4(x))),
            MatrixToQuat => out.copy_from_slice(&mat_to_quat(&m9(x))),
            QuatTo6d => out.copy_from_slice(&quat_to_mat(&q4(x))[..6]),
            SixdToQuat => out.copy_from_slice(&mat_to_quat(&sixd_to_mat(&d6(x)))),
            MatrixTo6d => out.copy_from_slice(&x[..6]),
            SixdToMatrix => out.copy_from_slice(&sixd_to_mat(&d6(x))),
            AxisAngleToQuat => out.copy_from_slice(&axis_angle_to_quat(&v3(x))),
            QuatToAxisAngle => out.copy_from_slice(&quat_to_axis_angle(&q4(x))),
            EulerToQuat(o) => out.copy_from_slice(&euler_to_quat(&v3(x), *o)),
            QuatToEuler(o) => out.copy_from_slice(&quat_to_euler(&q4(x), *o)),
        }
    }
}

/// Applies `op` to every element of `input` (length `n * in_width`),
/// writing `n * out_width` values into `out`.
pub fn rot_batch<T: Real>(op: RotOp, input: &[T], out: &mut [T]) -> Result<()> {
    let (wi, wo) = op.widths();
    if input.len() % wi != 0 || out.len() / wo != input.len() / wi || out.len() % wo != 0 {
        return Err(CoreError::Shape(
            "x".into(),
            format!("length {} is not a multiple of {wi} or does not match the output", input.len()),
        ));
    }
    out.par_chunks_mut(wo * 64).zip(input.par_chunks(wi * 64)).for_each(|(o, i)| {
        let mut xi = [0.0f64; 9];
        let mut xo = [0.0f64; 9];
        for (oc, ic) in o.chunks_exact_mut(wo).zip(i.chunks_exact(wi)) {
            for (d, s) in xi.iter_mut().zip(ic) {
                *d = s.to_f64();
            }
            op.apply(&xi[..wi], &mut xo[..wo]);
            for (d, s) in oc.iter_mut().zip(&xo[..wo]) {
                *d = T::from_f64(*s);
            }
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
    fn rand_quat(seed: &mut u64) -> Quat {
        quat_normalize(&[lcg(seed), lcg(seed), lcg(seed), lcg(seed)])
    }

    #[test]
    fn mul_matches_matrix_product() {
        let mut s = 1;
        for _ in 0..100 {
            let a = rand_quat(&mut s);
            let b = rand_quat(&mut s);
            let m = mat_mul(&quat_to_mat(&a), &quat_to_mat(&b));
            assert!(close(&quat_to_mat(&quat_mul(&a, &b)), &m, 1e-12));
        }
    }

    #[test]
    fn matrix_roundtrip_and_sixd() {
        let mut s = 2;
        for _ in 0..200 {
            let q = rand_quat(&mut s);
            let q = if q[3] < 0.0 { [-q[0], -q[1], -q[2], -q[3]] } else { q };
            let m = quat_to_mat(&q);
            assert!(close(&mat_to_quat(&m), &q, 1e-10));
            let mut d = [0.0; 6];
            d.copy_from_slice(&m[..6]);
            assert!(close(&sixd_to_mat(&d), &m, 1e-12));
        }
    }

    #[test]
    fn unnormalised_matrix_is_r_of_normalised() {
        let q = [0.3, -1.2, 0.5, 2.0];
        assert!(close(&quat_to_mat(&q), &quat_to_mat(&quat_normalize(&q)), 1e-12));
    }

    #[test]
    fn euler_known_values_and_roundtrip() {
        // Rz(90): x axis -> y axis
        let o = EulerOrder::parse("order", "ZXY").unwrap();
        let q = euler_to_quat(&[90.0, 0.0, 0.0], o);
        let v = mat_vec(&quat_to_mat(&q), &[1.0, 0.0, 0.0]);
        assert!(close(&v, &[0.0, 1.0, 0.0], 1e-12));
        let mut s = 3;
        for name in ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"] {
            let o = EulerOrder::parse("order", name).unwrap();
            for _ in 0..50 {
                let q = rand_quat(&mut s);
                let e = quat_to_euler(&q, o);
                let q2 = euler_to_quat(&e, o);
                assert!(quat_dot(&q, &q2).abs() > 1.0 - 1e-10, "{name}");
            }
            // gimbal lock
            let q = euler_to_quat(&[30.0, 90.0, 10.0], o);
            let q2 = euler_to_quat(&quat_to_euler(&q, o), o);
            assert!(quat_dot(&q, &q2).abs() > 1.0 - 1e-8, "gimbal {name}");
        }
        assert!(EulerOrder::parse("order", "XXY").is_err());
    }

    #[test]
    fn axis_angle_roundtrip() {
        let mut s = 4;
        for _ in 0..100 {
            let q = rand_quat(&mut s);
            let v = quat_to_axis_angle(&q);
            assert!(quat_dot(&axis_angle_to_quat(&v), &q).abs() > 1.0 - 1e-12);
        }
        assert!(close(&axis_angle_to_quat(&[0.0; 3]), &QUAT_IDENTITY, 1e-15));
    }

    #[test]
    fn slerp_endpoints_and_midpoint() {
        let a = QUAT_IDENTITY;
        let b = axis_quat(2, 1.0);
        assert!(close(&quat_slerp(&a, &b, 0.0), &a, 1e-12));
        assert!(close(&quat_slerp(&a, &b, 1.0), &b, 1e-12));
        assert!(close(&quat_slerp(&a, &b, 0.5), &axis_quat(2, 0.5), 1e-12));
        // shortest path: -b is the same rotation
        let nb = [-b[0], -b[1], -b[2], -b[3]];
        assert!(close(&quat_slerp(&a, &nb, 0.5), &axis_quat(2, 0.5), 1e-12));
    }

    #[test]
    fn batch_f32() {
        let x: Vec<f32> = vec![0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 3.0, 0.0];
        let mut out = vec![0f32; 8];
        rot_batch(RotOp::QuatNormalize, &x, &mut out).unwrap();
        assert_eq!(out, vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0]);
        assert!(rot_batch(RotOp::QuatNormalize, &x[..7], &mut out).is_err());
    }
}
