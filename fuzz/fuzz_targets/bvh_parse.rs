//! Fuzz the BVH parser and the Motion builder: neither may panic or hang on any
//! bytes; whatever the parser accepts must format and re-parse to the same
//! layout (values within 1e-4 relative), and whatever the builder accepts must
//! be a consistent Motion, the same one whether it is built straight from the
//! bytes (`load_bytes`, which `ninb.load_bvh` calls) or from the parsed raw file
//! (`build_motion`, which `ninb.io.raw_to_motion` calls).
#![no_main]
use libfuzzer_sys::fuzz_target;
use ninb_core::bvh;

const SCALE: f64 = 0.01;

fn check_motion(m: &bvh::BvhMotion) {
    let j = m.names.len();
    assert!(j > 0 && m.n_frames > 0);
    assert_eq!(m.parents.len(), j);
    assert_eq!(m.parents[0], -1);
    assert!(m.parents.iter().enumerate().skip(1).all(|(k, &p)| p >= 0 && p < k as i32));
    assert_eq!((m.offsets.len(), m.end_sites.len(), m.channels.len()), (j, j, j));
    assert_eq!(m.local_rot.len(), m.n_frames * j * 4);
    assert_eq!(m.root_pos.len(), m.n_frames * 3);
    if let Some(alt) = &m.euler_alt {
        assert_eq!(alt.len(), m.n_frames * j);
    }
    // rotations come from finite angles: always finite unit quaternions
    for q in m.local_rot.chunks_exact(4) {
        let n2: f64 = q.iter().map(|v| v * v).sum();
        assert!((n2 - 1.0).abs() < 1e-9, "quaternion {q:?} is not unit");
    }
    assert!(m.fps > 0.0);
    assert_eq!(m.scale, SCALE);
}

fuzz_target!(|data: &[u8]| {
    let parsed = bvh::parse(data, "fuzz.bvh");
    if let Ok(raw) = &parsed {
        assert_eq!(raw.frames.len(), raw.n_frames * raw.total_channels());
        assert!(raw.frames.iter().all(|v| v.is_finite()));
        assert!(raw.parents.iter().enumerate().all(|(j, &p)| p >= -1 && p < j as i32));
        if raw.validate("fuzz.bvh").is_ok() {
            let text = bvh::format(raw).expect("format of a parsed file");
            let back = bvh::parse(text.as_bytes(), "back.bvh").expect("re-parse of formatted text");
            assert_eq!(raw.names, back.names);
            assert_eq!(raw.parents, back.parents);
            assert_eq!(raw.channels, back.channels);
            assert_eq!(raw.n_frames, back.n_frames);
            for (a, b) in raw.frames.iter().zip(&back.frames) {
                assert!((a - b).abs() <= 1e-4 * a.abs().max(1.0), "{a} vs {b}");
            }
        }
    }
    let loaded = bvh::load_bytes(data, "fuzz.bvh", SCALE);
    match (&parsed, &loaded) {
        (Err(e), Err(f)) => assert_eq!(e, f, "load_bytes must report the parser's error"),
        (Err(e), Ok(_)) => panic!("load_bytes accepted what the parser refused: {e}"),
        (Ok(raw), _) => {
            let built = bvh::build_motion(raw, SCALE, "fuzz.bvh", None);
            match (&loaded, &built) {
                (Ok(m), Ok(b)) => {
                    check_motion(m);
                    // NaN never equals itself: a NaN anywhere fails here too
                    assert!(m == b, "load_bytes and build_motion built different Motions");
                }
                (Err(_), Err(_)) => {}
                (l, b) => panic!("load_bytes {:?} but build_motion {:?}", l.is_ok(), b.is_ok()),
            }
        }
    }
});
