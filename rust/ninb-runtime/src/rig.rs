//! Keys on any humanoid rig: joint maps (`ninb.rig.JointMap`, schema `ninb-joint-map`), the
//! rig's units from its height (`ninb.rig.units`) and retargeting between rigs from the mapped
//! joints' world positions (`ninb.rig.retarget`), as the Python pipeline does them.
//!
//! Nothing reads a source joint's local rotation (rest poses and joint frames differ between
//! rigs): each mapped target bone is turned onto the source bone's world direction. The hips and
//! the chest take a full frame (their bone up the spine and the left-right axis of the thighs or
//! of the shoulders), every other bone the smallest rotation from where its parent and its held
//! rotation carry it (its twist comes from the bones above and the hold), a bent upper arm or
//! thigh the twist of its hinge's plane. The root path is the source's hips path scaled by the
//! ratio of leg lengths, moved so that the lowest foot is as high as the source's.

use crate::error::{Result, RuntimeError};
use glam::{DMat3, DQuat, DVec3};
use ninb_core::rotation::{axis_angle_to_quat, matrix, quat_of_matrix, quat_to_axis_angle};
use serde_json::Value;

/// The joint map document's `format`.
pub const MAP_FORMAT: &str = "ninb-joint-map";

/// Every role, root first, each after its parent role (`ninb.rig.roles.ROLES`).
pub const ROLES: [&str; 23] = [
    "hips", "spine", "spine1", "spine2", "chest", "neck", "head", "clavicle_l", "upper_arm_l", "forearm_l", "hand_l",
    "thigh_l", "shin_l", "foot_l", "toe_l", "clavicle_r", "upper_arm_r", "forearm_r", "hand_r", "thigh_r", "shin_r",
    "foot_r", "toe_r",
];
/// Roles a rig may lack.
pub const OPTIONAL: [&str; 8] = ["spine", "spine1", "spine2", "neck", "clavicle_l", "clavicle_r", "toe_l", "toe_r"];
const EPS: f64 = 1e-9;
/// Sine of the bend below which a limb counts as straight, and above which as fully bent.
const BENT: (f64, f64) = (0.05, 0.2);

/// Per role, the roles its bone points at, in order of preference.
fn aims(role: &str) -> &'static [&'static str] {
    match role {
        "spine" => &["spine1", "spine2", "chest", "neck"],
        "spine1" => &["spine2", "chest", "neck"],
        "spine2" => &["chest", "neck"],
        "neck" => &["head"],
        "clavicle_l" => &["upper_arm_l"],
        "clavicle_r" => &["upper_arm_r"],
        "upper_arm_l" => &["forearm_l"],
        "upper_arm_r" => &["forearm_r"],
        "forearm_l" => &["hand_l"],
        "forearm_r" => &["hand_r"],
        "thigh_l" => &["shin_l"],
        "thigh_r" => &["shin_r"],
        "shin_l" => &["foot_l"],
        "shin_r" => &["foot_r"],
        "foot_l" => &["toe_l"],
        "foot_r" => &["toe_r"],
        _ => &[],
    }
}

fn role_index(role: &str) -> usize {
    ROLES.iter().position(|r| *r == role).expect("a role of ROLES")
}

fn fail(msg: impl Into<String>) -> RuntimeError {
    RuntimeError::Keyframes(msg.into())
}

/// role -> joint name of one skeleton.
#[derive(Debug, Clone, PartialEq)]
pub struct JointMap {
    /// Per role of [`ROLES`], the joint's name (`None`: an optional role the rig lacks).
    pub roles: Vec<Option<String>>,
    pub preset: Option<String>,
}

/// A skeleton as retargeting needs it: names, parents (`-1` at the root), offsets (metres).
#[derive(Debug, Clone)]
pub struct Rig {
    pub names: Vec<String>,
    pub parents: Vec<i64>,
    pub offsets: Vec<[f64; 3]>,
}

impl Rig {
    pub fn n_joints(&self) -> usize {
        self.names.len()
    }
}

/// Joint index per role of [`ROLES`] on one rig.
pub type RoleIndex = [Option<usize>; 23];

impl JointMap {
    /// A map from a parsed JSON document (`where` names it in errors).
    pub fn from_value(v: &Value, wh: &str) -> Result<JointMap> {
        let d = v.as_object().ok_or_else(|| fail(format!("{wh}: expected a JSON object")))?;
        if let Some(f) = d.get("format") {
            if f.as_str() != Some(MAP_FORMAT) {
                return Err(fail(format!("{wh}: format: expected {MAP_FORMAT:?}, got {f}")));
            }
        }
        let preset = match d.get("preset") {
            None | Some(Value::Null) => None,
            Some(Value::String(s)) => Some(s.clone()),
            Some(other) => return Err(fail(format!("{wh}: preset: expected a string, got {other}"))),
        };
        let roles = d
            .get("roles")
            .and_then(Value::as_object)
            .ok_or_else(|| fail(format!("{wh}: roles: expected an object of role -> joint name")))?;
        let mut out = vec![None; ROLES.len()];
        for (role, name) in roles {
            let Some(i) = ROLES.iter().position(|r| r == role) else {
                return Err(fail(format!("{wh}: unknown role {role:?}; roles: {}", ROLES.join(", "))));
            };
            match name.as_str() {
                Some(n) if !n.is_empty() => out[i] = Some(n.to_string()),
                _ => return Err(fail(format!("{wh}: role {role:?}: expected a joint name, got {name}"))),
            }
        }
        let missing: Vec<&str> =
            ROLES.iter().zip(&out).filter(|(r, n)| n.is_none() && !OPTIONAL.contains(r)).map(|(r, _)| *r).collect();
        if !missing.is_empty() {
            return Err(fail(format!("{wh}: no joint for the roles {}", missing.join(", "))));
        }
        for (i, a) in out.iter().enumerate() {
            if let Some(a) = a {
                if let Some(k) = out[..i].iter().position(|b| b.as_deref() == Some(a.as_str())) {
                    return Err(fail(format!("{wh}: joint {a:?} is mapped to two roles, {} and {}", ROLES[k], ROLES[i])));
                }
            }
        }
        Ok(JointMap { roles: out, preset })
    }

    /// A map from JSON text.
    pub fn parse(text: &str, wh: &str) -> Result<JointMap> {
        let v: Value = serde_json::from_str(text).map_err(|e| fail(format!("{wh}: not valid JSON ({e})")))?;
        JointMap::from_value(&v, wh)
    }

    fn name(&self, role: &str) -> &str {
        self.roles[role_index(role)].as_deref().unwrap_or("")
    }

    /// Joint index per role on `rig`; refuses a name the rig lacks and chains that do not
    /// follow the hierarchy (`JointMap.indices`).
    pub fn indices(&self, rig: &Rig) -> Result<RoleIndex> {
        let mut out: RoleIndex = [None; 23];
        for (i, name) in self.roles.iter().enumerate() {
            let Some(name) = name else { continue };
            match rig.names.iter().position(|n| n == name) {
                Some(j) => out[i] = Some(j),
                None => {
                    let shown = rig.names.iter().take(12).map(String::as_str).collect::<Vec<_>>().join(", ");
                    return Err(fail(format!(
                        "joint map: role {} names joint {name:?}, which the skeleton does not have ({} joints: {shown}{})",
                        ROLES[i],
                        rig.n_joints(),
                        if rig.n_joints() > 12 { " ..." } else { "" }
                    )));
                }
            }
        }
        let above = |a: usize, b: usize| {
            let mut b = b as i64;
            while b >= 0 {
                b = rig.parents[b as usize];
                if b == a as i64 {
                    return true;
                }
            }
            false
        };
        for role in ROLES {
            let Some(r) = out[role_index(role)] else { continue };
            if let Some(aim) = aims(role).iter().find(|a| out[role_index(a)].is_some()) {
                if !above(r, out[role_index(aim)].unwrap()) {
                    return Err(fail(format!(
                        "joint map: {role} ({}) is not above {aim} ({}) in the hierarchy",
                        self.name(role),
                        self.name(aim)
                    )));
                }
            }
        }
        let hips = out[0].unwrap();
        for top in ["chest", "thigh_l", "thigh_r"] {
            if !above(hips, out[role_index(top)].unwrap()) {
                return Err(fail(format!("joint map: hips ({}) is not above {top} ({})", self.name("hips"), self.name(top))));
            }
        }
        Ok(out)
    }
}

fn at(idx: &RoleIndex, role: &str) -> Option<usize> {
    idx[role_index(role)]
}

fn need(idx: &RoleIndex, role: &str) -> usize {
    at(idx, role).expect("a required role")
}

/// Joints after `top` down to `bottom` (inclusive), top-down.
fn path_down(parents: &[i64], top: usize, bottom: usize) -> Result<Vec<usize>> {
    let mut out = vec![];
    let mut j = bottom as i64;
    while j != top as i64 {
        if j < 0 {
            return Err(fail(format!("rig: joint {bottom} is not below joint {top}")));
        }
        out.push(j as usize);
        j = parents[j as usize];
    }
    out.reverse();
    Ok(out)
}

fn chain(rig: &Rig, top: usize, bottom: usize) -> Result<f64> {
    Ok(path_down(&rig.parents, top, bottom)?.iter().map(|&k| DVec3::from_array(rig.offsets[k]).length()).sum())
}

/// Mean over both legs of the bone lengths from the thigh down to the foot.
pub fn leg_length(rig: &Rig, idx: &RoleIndex) -> Result<f64> {
    let mut total = 0.0;
    for side in ["l", "r"] {
        let c = [format!("thigh_{side}"), format!("shin_{side}"), format!("foot_{side}")];
        for w in c.windows(2) {
            total += chain(rig, need(idx, &w[0]), need(idx, &w[1]))?;
        }
    }
    Ok(total / 2.0)
}

/// Unit name -> metres per unit (`ninb.rig.units.UNITS`).
pub const UNITS: [(&str, f64); 7] =
    [("m", 1.0), ("cm", 0.01), ("mm", 0.001), ("in", 0.0254), ("ft", 0.3048), ("dm", 0.1), ("cmu", 0.0254 / 0.45)];
const TYPICAL_HEIGHT: f64 = 1.7;
const HEIGHT_RANGE: (f64, f64) = (0.5, 3.0);

/// Standing height along the bones (rig units): leg, hips to head, and a sixth of that above.
pub fn rig_height(rig: &Rig, idx: &RoleIndex) -> Result<f64> {
    Ok(1.2 * (leg_length(rig, idx)? + chain(rig, need(idx, "hips"), need(idx, "head"))?))
}

/// `(unit, metres per unit)` of a rig whose lengths are in unknown units (`infer_units`).
pub fn infer_units(rig: &Rig, idx: &RoleIndex) -> Result<(&'static str, f64)> {
    let h = rig_height(rig, idx)?;
    let leg = leg_length(rig, idx)?;
    let torso = chain(rig, need(idx, "hips"), need(idx, "head"))?;
    if !(h > 0.0 && h.is_finite()) {
        return Err(fail(format!("rig: height {h} along the bones: the legs or the spine have no length")));
    }
    let r = leg / torso.max(1e-12);
    if !(0.2 < r && r < 5.0) {
        return Err(fail(format!(
            "rig: implausible proportions: legs {leg:.3} and hips-to-head {torso:.3} (skeleton units); not a humanoid"
        )));
    }
    let mut best = UNITS[0];
    for u in UNITS {
        if (h * u.1 / TYPICAL_HEIGHT).ln().abs() < (h * best.1 / TYPICAL_HEIGHT).ln().abs() {
            best = u;
        }
    }
    let metres = h * best.1;
    if !(HEIGHT_RANGE.0..=HEIGHT_RANGE.1).contains(&metres) {
        return Err(fail(format!(
            "rig: implausible height {h:.3} (file units); no unit of m, cm, mm, in, ft, dm, cmu makes it 0.5 to 3 m"
        )));
    }
    Ok(best)
}

/// Checks that a rig already in metres has a person's height.
pub fn check_height(rig: &Rig, idx: &RoleIndex, scale: f64) -> Result<f64> {
    let h = rig_height(rig, idx)?;
    if !(h.is_finite() && (HEIGHT_RANGE.0..=HEIGHT_RANGE.1).contains(&h)) {
        return Err(fail(format!(
            "rig: implausible height {h:.3} m (file_scale {scale}); a person is 0.5 to 3 m"
        )));
    }
    Ok(h)
}

/// A motion for retargeting: `T x J` local rotations (joint 0 global) and `T` root positions.
#[derive(Debug, Clone)]
pub struct Poses {
    pub local_rot: Vec<DQuat>,
    pub root_pos: Vec<DVec3>,
}

impl Poses {
    pub fn n_frames(&self) -> usize {
        self.root_pos.len()
    }
}

/// World positions `T x J` of `poses` on `rig`.
pub fn world_positions(rig: &Rig, poses: &Poses) -> Vec<DVec3> {
    let j = rig.n_joints();
    let mut out = Vec::with_capacity(poses.n_frames() * j);
    let mut glob = vec![DMat3::IDENTITY; j];
    for t in 0..poses.n_frames() {
        let base = out.len();
        for k in 0..j {
            let r = matrix(poses.local_rot[t * j + k]);
            let p = rig.parents[k];
            if p < 0 {
                glob[k] = r;
                out.push(poses.root_pos[t]);
            } else {
                let p = p as usize;
                glob[k] = glob[p] * r;
                let v = out[base + p] + glob[p] * DVec3::from_array(rig.offsets[k]);
                out.push(v);
            }
        }
    }
    out
}

fn unit(v: DVec3) -> DVec3 {
    v / v.length().max(EPS)
}

/// Orthonormal columns (across, up, across x up) from two directions.
fn frame(up: DVec3, across: DVec3) -> DMat3 {
    let y = unit(up);
    let x = unit(across - across.dot(y) * y);
    DMat3::from_cols(x, y, x.cross(y))
}

/// The smallest rotation turning `a` onto `b` (identity where one is zero).
fn swing(a: DVec3, b: DVec3) -> DMat3 {
    if a.length() < EPS || b.length() < EPS {
        return DMat3::IDENTITY;
    }
    let (ua, ub) = (unit(a), unit(b));
    let w = 1.0 + ua.dot(ub);
    let q = if w < 1e-8 {
        let other = if ua.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
        let ax = unit(ua.cross(other));
        DQuat::from_xyzw(ax.x, ax.y, ax.z, 0.0)
    } else {
        let ax = ua.cross(ub);
        DQuat::from_xyzw(ax.x, ax.y, ax.z, w)
    };
    matrix(q)
}

/// Sine of the angle between two bones.
fn bent(a: DVec3, b: DVec3) -> f64 {
    unit(a).cross(unit(b)).length()
}

struct Target<'a> {
    rig: &'a Rig,
    hold: &'a [DMat3], // T x J
    t: usize,
}

impl Target<'_> {
    /// `T` vectors from joint `top` to `bottom` in `top`'s frame, unsolved joints at their hold.
    fn vec(&self, top: usize, bottom: usize) -> Result<Vec<DVec3>> {
        let path = path_down(&self.rig.parents, top, bottom)?;
        let j = self.rig.n_joints();
        let last = DVec3::from_array(self.rig.offsets[*path.last().unwrap_or(&bottom)]);
        Ok((0..self.t)
            .map(|t| {
                let mut v = last;
                for &k in path[..path.len().saturating_sub(1)].iter().rev() {
                    v = DVec3::from_array(self.rig.offsets[k]) + self.hold[t * j + k] * v;
                }
                v
            })
            .collect())
    }
}

fn min_len(v: &[DVec3]) -> f64 {
    v.iter().map(|x| x.length()).fold(f64::INFINITY, f64::min)
}

fn max_len(v: &[DVec3]) -> f64 {
    v.iter().map(|x| x.length()).fold(0.0, f64::max)
}

fn sub(a: &[DVec3], b: &[DVec3]) -> Vec<DVec3> {
    a.iter().zip(b).map(|(x, y)| *x - *y).collect()
}

struct Solver<'a> {
    sp: Vec<Option<Vec<DVec3>>>, // per role: the source joint's T world positions
    tidx: &'a RoleIndex,
    tg: Target<'a>,
}

impl Solver<'_> {
    fn sp(&self, role: &str) -> Option<&Vec<DVec3>> {
        self.sp[role_index(role)].as_ref()
    }

    fn both(&self, role: &str) -> bool {
        self.sp(role).is_some() && at(self.tidx, role).is_some()
    }

    /// The first of `options` both rigs have at a distance from `role`, with its rest vector
    /// from target joint `k`.
    fn reach(&self, role: &str, k: usize, options: &[&'static str]) -> Result<Option<(&'static str, Vec<DVec3>)>> {
        let src = self.sp(role).expect("a source role");
        for &aim in options {
            if self.both(aim) {
                let rest = self.tg.vec(k, need(self.tidx, aim))?;
                if min_len(&rest) > EPS && min_len(&sub(self.sp(aim).unwrap(), src)) > EPS {
                    return Ok(Some((aim, rest)));
                }
            }
        }
        Ok(None)
    }

    /// World rotations (`T`) of target joint `k` playing `role`, or `None` to keep its hold.
    fn solve(&self, role: &'static str, k: usize, gp: &[DMat3]) -> Result<Option<Vec<DMat3>>> {
        let Some(src) = self.sp(role) else { return Ok(None) };
        let t = self.tg.t;
        let j = self.tg.rig.n_joints();
        if role == "hips" || role == "chest" {
            let options: &[&str] =
                if role == "hips" { &["spine", "spine1", "spine2", "chest", "neck", "head"] } else { &["neck", "head"] };
            let Some((up, up_rest)) = self.reach(role, k, options)? else { return Ok(None) };
            let (mut left, mut right) = if role == "hips" { ("thigh_l", "thigh_r") } else { ("upper_arm_l", "upper_arm_r") };
            if role == "chest" && self.both("clavicle_l") && self.both("clavicle_r") {
                let apart = |a: &[DVec3], b: &[DVec3]| min_len(a) > 0.2 * max_len(b);
                let s_cl = sub(self.sp("clavicle_l").unwrap(), self.sp("clavicle_r").unwrap());
                let s_arm = sub(self.sp(left).unwrap(), self.sp(right).unwrap());
                let t_cl = sub(&self.tg.vec(k, need(self.tidx, "clavicle_l"))?, &self.tg.vec(k, need(self.tidx, "clavicle_r"))?);
                let t_arm = sub(&self.tg.vec(k, need(self.tidx, left))?, &self.tg.vec(k, need(self.tidx, right))?);
                if apart(&s_cl, &s_arm) && apart(&t_cl, &t_arm) {
                    (left, right) = ("clavicle_l", "clavicle_r");
                }
            }
            let (sl, sr) = (self.sp(left).unwrap(), self.sp(right).unwrap());
            let across_rest = sub(&self.tg.vec(k, need(self.tidx, left))?, &self.tg.vec(k, need(self.tidx, right))?);
            let su = self.sp(up).unwrap();
            return Ok(Some(
                (0..t)
                    .map(|f| frame(su[f] - src[f], sl[f] - sr[f]) * frame(up_rest[f], across_rest[f]).transpose())
                    .collect(),
            ));
        }
        let Some((aim, rest)) = self.reach(role, k, aims(role))? else { return Ok(None) };
        let sa = self.sp(aim).unwrap();
        let base: Vec<DMat3> = (0..t).map(|f| gp[f] * self.tg.hold[f * j + k]).collect();
        let want = sub(sa, src);
        let g: Vec<DMat3> = (0..t).map(|f| swing(base[f] * rest[f], want[f]) * base[f]).collect();
        if !(role.starts_with("upper_arm") || role.starts_with("thigh")) {
            return Ok(Some(g));
        }
        let Some((nxt, _)) = self.reach(aim, need(self.tidx, aim), aims(aim))? else { return Ok(Some(g)) };
        let rest_next = sub(&self.tg.vec(k, need(self.tidx, nxt))?, &rest);
        let src_next = sub(self.sp(nxt).unwrap(), sa);
        let w: Vec<f64> = (0..t)
            .map(|f| {
                let bend = bent(want[f], src_next[f]).min(bent(rest[f], rest_next[f]));
                ((bend - BENT.0) / (BENT.1 - BENT.0)).clamp(0.0, 1.0)
            })
            .collect();
        if w.iter().all(|&x| x == 0.0) {
            return Ok(Some(g));
        }
        Ok(Some(
            (0..t)
                .map(|f| {
                    let planar = frame(want[f], src_next[f]) * frame(rest[f], rest_next[f]).transpose();
                    let turn = quat_to_axis_angle(&quat_of_matrix(&(planar * g[f].transpose())).to_array());
                    let q = DQuat::from_array(axis_angle_to_quat(&turn.map(|x| x * w[f])));
                    matrix(q) * g[f]
                })
                .collect(),
        ))
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// `motion` on `src` (roles `sidx`) retargeted onto `tgt` (roles `tidx`); `hold`: `T x J_tgt`
/// local rotations of the target joints not solved (default: their rest).
pub fn retarget(
    src: &Rig,
    sidx: &RoleIndex,
    motion: &Poses,
    tgt: &Rig,
    tidx: &RoleIndex,
    hold: Option<&[DQuat]>,
) -> Result<Poses> {
    let (t, j) = (motion.n_frames(), tgt.n_joints());
    let hmat: Vec<DMat3> = match hold {
        Some(h) => {
            if h.len() != t * j {
                return Err(RuntimeError::Internal(format!("hold: expected {t} x {j} rotations, got {}", h.len())));
            }
            h.iter().map(|q| matrix(*q)).collect()
        }
        None => vec![DMat3::IDENTITY; t * j],
    };
    let world = world_positions(src, motion);
    let sj = src.n_joints();
    let sp: Vec<Option<Vec<DVec3>>> =
        sidx.iter().map(|i| i.map(|i| (0..t).map(|f| world[f * sj + i]).collect())).collect();
    let ratio = leg_length(tgt, tidx)? / leg_length(src, sidx)?.max(EPS);
    let solver = Solver { sp, tidx, tg: Target { rig: tgt, hold: &hmat, t } };
    let mut role_of: Vec<Option<&'static str>> = vec![None; j];
    for (r, i) in ROLES.iter().zip(tidx) {
        if let Some(i) = i {
            role_of[*i] = Some(r);
        }
    }
    let mut g = vec![DMat3::IDENTITY; t * j]; // joint-major: g[k * t + f]
    let mut pos = vec![DVec3::ZERO; t * j];
    let eye = vec![DMat3::IDENTITY; t];
    for k in 0..j {
        let p = tgt.parents[k];
        let gp: Vec<DMat3> = if p < 0 { eye.clone() } else { g[p as usize * t..(p as usize + 1) * t].to_vec() };
        if p >= 0 {
            let off = DVec3::from_array(tgt.offsets[k]);
            for f in 0..t {
                pos[k * t + f] = pos[p as usize * t + f] + gp[f] * off;
            }
        }
        let solved = match role_of[k] {
            Some(role) => solver.solve(role, k, &gp)?,
            None => None,
        };
        for f in 0..t {
            g[k * t + f] = match &solved {
                Some(s) => s[f],
                None => gp[f] * hmat[f * j + k],
            };
        }
    }
    let mut local = Vec::with_capacity(t * j);
    for f in 0..t {
        for k in 0..j {
            let p = tgt.parents[k];
            let m = if p < 0 { g[k * t + f] } else { g[p as usize * t + f].transpose() * g[k * t + f] };
            local.push(quat_of_matrix(&m));
        }
    }
    let hips = need(tidx, "hips");
    let ships = solver.sp("hips").expect("hips");
    let mut root: Vec<DVec3> = (0..t).map(|f| ships[f] * ratio - pos[hips * t + f]).collect();
    let feet: Vec<&str> = ["foot_l", "foot_r", "toe_l", "toe_r"].into_iter().filter(|r| solver.both(r)).collect();
    let gap: Vec<f64> = (0..t)
        .map(|f| {
            let src_low = feet.iter().map(|r| solver.sp(r).unwrap()[f].y * ratio).fold(f64::INFINITY, f64::min);
            let tgt_low = feet.iter().map(|r| root[f].y + pos[need(tidx, r) * t + f].y).fold(f64::INFINITY, f64::min);
            src_low - tgt_low
        })
        .collect();
    let lift = median(gap);
    for r in &mut root {
        r.y += lift;
    }
    // sign continuity along time (`ninb.motion.quat_fix`)
    for f in 1..t {
        for k in 0..j {
            if local[f * j + k].dot(local[(f - 1) * j + k]) < 0.0 {
                local[f * j + k] = -local[f * j + k];
            }
        }
    }
    Ok(Poses { local_rot: local, root_pos: root })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn swing_turns_a_onto_b() {
        for (a, b) in [
            (DVec3::new(1.0, 0.0, 0.0), DVec3::new(0.0, 2.0, 0.0)),
            (DVec3::new(0.3, -1.0, 0.2), DVec3::new(-0.3, 1.0, -0.2)), // opposite: a half turn
            (DVec3::new(0.0, 0.0, 1.0), DVec3::new(0.0, 0.0, 5.0)),
        ] {
            let r = swing(a, b);
            assert!((r * a.normalize() - b.normalize()).length() < 1e-12, "{a} -> {b}");
            assert!((r.determinant() - 1.0).abs() < 1e-12);
        }
        assert_eq!(swing(DVec3::ZERO, DVec3::X), DMat3::IDENTITY);
    }

    #[test]
    fn frame_is_a_rotation_with_up_as_y() {
        let f = frame(DVec3::new(0.1, 1.0, 0.0), DVec3::new(1.0, 0.3, 0.2));
        assert!((f.transpose() * f - DMat3::IDENTITY).to_cols_array().iter().all(|x| x.abs() < 1e-12));
        assert!((f.determinant() - 1.0).abs() < 1e-12);
        assert!((f.y_axis - DVec3::new(0.1, 1.0, 0.0).normalize()).length() < 1e-12);
    }

    #[test]
    fn maps_refuse_duplicates_and_missing_roles() {
        let roles: Vec<String> =
            ROLES.iter().filter(|r| !OPTIONAL.contains(r)).map(|r| format!("\"{r}\": \"J_{r}\"")).collect();
        let good = format!("{{\"format\": \"ninb-joint-map\", \"roles\": {{{}}}}}", roles.join(", "));
        let m = JointMap::parse(&good, "map").unwrap();
        assert_eq!(m.roles[0].as_deref(), Some("J_hips"));
        assert!(m.roles[role_index("spine")].is_none());
        let dup = good.replace("\"J_head\"", "\"J_hips\"");
        assert!(JointMap::parse(&dup, "map").unwrap_err().to_string().contains("mapped to two roles"));
        let missing = good.replace("\"hand_l\": \"J_hand_l\", ", "");
        assert!(JointMap::parse(&missing, "map").unwrap_err().to_string().contains("no joint for the roles hand_l"));
        let other = good.replace("ninb-joint-map", "something");
        assert!(JointMap::parse(&other, "map").unwrap_err().to_string().contains("format"));
    }
}
