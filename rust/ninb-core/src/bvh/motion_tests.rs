use super::*;
use glam::DQuat;

fn axis(axis: usize, deg: f64) -> DQuat {
    let (s, c) = (0.5 * deg.to_radians()).sin_cos();
    let mut v = [0.0, 0.0, 0.0, c];
    v[axis] = s;
    DQuat::from_array(v)
}

fn quat(m: &BvhMotion, t: usize, j: usize) -> [f64; 4] {
    let o = (t * m.names.len() + j) * 4;
    m.local_rot[o..o + 4].try_into().unwrap()
}

fn close(a: [f64; 4], b: DQuat) -> bool {
    a.iter().zip(b.to_array()).all(|(x, y)| (x - y).abs() < 1e-14)
}

fn bvh(root: &str, joint: &str, frames: &[&str]) -> String {
    format!(
        "HIERARCHY\nROOT A\n{{\n OFFSET 1 2 3\n CHANNELS {root}\n JOINT B\n {{\n  OFFSET 0 10 0\n  CHANNELS {joint}\n  \
         End Site\n  {{\n   OFFSET 0 1 0\n  }}\n }}\n}}\nMOTION\nFrames: {}\nFrame Time: 0.05\n{}\n",
        frames.len(),
        frames.join("\n")
    )
}

#[test]
fn channels_compose_in_the_order_written() {
    let text = bvh("6 Xposition Yposition Zposition Zrotation Xrotation Yrotation", "2 Yrotation Xrotation", &["1 2 3 10 20 30 40 50"]);
    let m = load_bytes(text.as_bytes(), "a.bvh", 0.5).unwrap();
    assert_eq!(m.names, ["A", "B"]);
    assert!(m.prefix.is_empty());
    assert!(close(quat(&m, 0, 0), axis(2, 10.0) * axis(0, 20.0) * axis(1, 30.0)));
    assert!(close(quat(&m, 0, 1), axis(1, 40.0) * axis(0, 50.0)));
    assert_eq!(m.root_pos, [0.5, 1.0, 1.5]);
    assert_eq!(m.offsets, [[0.0; 3], [0.0, 5.0, 0.0]]);
    assert_eq!(m.end_sites, [None, Some([0.0, 0.5, 0.0])]);
    assert_eq!(m.root_offset, [1.0, 2.0, 3.0]);
    assert_eq!((m.fps, m.scale, m.euler_alt.is_none()), (20.0, 0.5, true));
}

#[test]
fn moving_only_child_becomes_the_root() {
    let six = "6 Xposition Yposition Zposition Zrotation Xrotation Yrotation";
    let text = bvh(six, six, &["5 0 0 0 0 90 0 10 0 0 0 0", "5 0 0 0 0 90 1 10 0 0 0 0"]);
    let m = load_bytes(text.as_bytes(), "a.bvh", 1.0).unwrap();
    assert_eq!(m.names, ["B"]);
    assert_eq!(m.prefix, [PrefixNode { name: "A".into(), offset: [1.0, 2.0, 3.0], channels: bvh_channels(six) }]);
    // A turns 90 degrees about Y: B's translation (0, 10, 0) stays, (1, 10, 0) becomes (0, 10, -1)
    let p: Vec<f64> = m.root_pos.iter().map(|v| (v * 1e12).round() / 1e12).collect();
    assert_eq!(p, [5.0, 10.0, 0.0, 5.0, 10.0, -1.0]);
    assert!(close(quat(&m, 0, 0), axis(1, 90.0)));
}

fn bvh_channels(list: &str) -> Vec<Channel> {
    list.split(' ').skip(1).map(|c| Channel::from_name(c.as_bytes()).unwrap()).collect()
}

#[test]
fn signs_are_continuous_and_the_branch_is_recorded() {
    let text = bvh("3 Zrotation Xrotation Yrotation", "1 Zrotation", &["0 0 0 350", "0 120 0 10", "0 0 0 10"]);
    let m = load_bytes(text.as_bytes(), "a.bvh", 1.0).unwrap();
    // 350 -> 10 degrees: the raw quaternions' dot product is negative, so frame 1 flips
    assert!(close(quat(&m, 0, 1), axis(2, 350.0)));
    assert!(close(quat(&m, 1, 1), -axis(2, 10.0)));
    assert!(close(quat(&m, 2, 1), -axis(2, 10.0)));
    assert_eq!(m.euler_alt, Some(vec![false, false, true, false, false, false]));
}

#[test]
fn errors_name_file_and_line() {
    // B moves but is not A's only child (C is its sibling)
    let text = "HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 1 Zrotation\n JOINT B\n {\n  OFFSET 0 10 0\n  \
                CHANNELS 1 Yposition\n  End Site\n  {\n   OFFSET 0 1 0\n  }\n }\n JOINT C\n {\n  OFFSET 1 0 0\n  \
                CHANNELS 0\n  End Site\n  {\n   OFFSET 0 1 0\n  }\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.05\n0 10\n0 11\n";
    let e = load_bytes(text.as_bytes(), "a.bvh", 1.0).unwrap_err();
    assert_eq!(e, CoreError::Bvh {
        file: "a.bvh".into(),
        line: 6,
        message: "joint 'B' has position channels that move; only the root may translate".into()
    });
    assert!(matches!(load_bytes(text.as_bytes(), "a.bvh", 0.0), Err(CoreError::Value(..))));
    assert!(matches!(load_many(&["x.bvh"], 1.0, Some(0)), Err(CoreError::Value(..))));
}

#[test]
fn load_many_returns_the_first_error_in_input_order() {
    let dir = std::env::temp_dir().join(format!("ninb-motion-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = dir.join("good.bvh");
    std::fs::write(&good, bvh("1 Zrotation", "1 Zrotation", &["1 2"])).unwrap();
    let bad = dir.join("bad.bvh");
    std::fs::write(&bad, "HIERARCHY\nROOT A\n").unwrap();
    let missing = dir.join("missing.bvh");
    let ms = load_many(&[&good, &good], 1.0, Some(2)).unwrap();
    assert_eq!(ms[0], load_file(&good, 1.0).unwrap());
    for _ in 0..20 {
        match load_many(&[&good, &bad, &missing, &good], 1.0, Some(2)) {
            Err(CoreError::Bvh { file, .. }) => assert_eq!(file, bad.to_string_lossy()),
            other => panic!("{other:?}"),
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn every_truncation_is_an_error_or_a_motion() {
    let six = "6 Xposition Yposition Zposition Zrotation Xrotation Yrotation";
    let text = bvh(six, six, &["5 0 0 0 0 90 0 10 0 0 0 0", "5 0 0 0 0 90 1 10 0 0 0 0"]);
    for k in 0..text.len() {
        let _ = load_bytes(&text.as_bytes()[..k], "cut.bvh", 1.0);
    }
    let mut raw = parse(text.as_bytes(), "a.bvh").unwrap();
    raw.frames.pop(); // inconsistent with n_frames x channels: refused, not a panic
    assert!(build_motion(&raw, 1.0, "a.bvh", None).is_err());
    let empty = RawBvh { names: vec![], parents: vec![], offsets: vec![], channels: vec![], end_sites: vec![], frame_time: 0.1, n_frames: 0, frames: vec![] };
    assert!(build_motion(&empty, 1.0, "e.bvh", None).is_err());
}
