//! Fuzz the BVH parser: it must never panic or hang, and whatever it accepts
//! must format and re-parse to the same layout (values within 1e-4 relative).
#![no_main]
use libfuzzer_sys::fuzz_target;
use ninb_core::bvh;

fuzz_target!(|data: &[u8]| {
    if let Ok(raw) = bvh::parse(data, "fuzz.bvh") {
        assert_eq!(raw.frames.len(), raw.n_frames * raw.total_channels());
        assert!(raw.frames.iter().all(|v| v.is_finite()));
        assert!(raw.parents.iter().enumerate().all(|(j, &p)| p >= -1 && p < j as i32));
        if raw.validate("fuzz.bvh").is_ok() {
            let text = bvh::format(&raw).expect("format of a parsed file");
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
});
