use super::*;

const SMALL: &str = "HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n\tJOINT Spine\n\t{\n\t\tOFFSET 0 10.5 0\n\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 0 5 0\n\t\t}\n\t}\n}\nMOTION\nFrames: 2\nFrame Time: 0.0333333\n1 2 3 4 5 6 7 8 9\n-1 -2 -3 -4 -5 -6 -7 -8 1e-5\n";

fn line_of(e: CoreError) -> (usize, String) {
    match e {
        CoreError::Bvh { line, message, .. } => (line, message),
        other => panic!("not a Bvh error: {other:?}"),
    }
}

#[test]
fn parses_small() {
    let r = parse(SMALL.as_bytes(), "s.bvh").unwrap();
    assert_eq!(r.names, vec!["Hips", "Spine"]);
    assert_eq!(r.parents, vec![-1, 0]);
    assert_eq!(r.offsets[1], [0.0, 10.5, 0.0]);
    assert_eq!(r.channels[1], vec![Channel::Zrotation, Channel::Xrotation, Channel::Yrotation]);
    assert_eq!(r.end_sites, vec![None, Some([0.0, 5.0, 0.0])]);
    assert_eq!(r.n_frames, 2);
    assert_eq!(r.frames.len(), 18);
    assert_eq!(r.frames[17], 1e-5);
    assert_eq!(r.channel_offsets(), vec![0, 6]);
}

#[test]
fn crlf_and_tabs() {
    let t = SMALL.replace('\n', "\r\n").replace(' ', "\t");
    let r = parse(t.as_bytes(), "s.bvh").unwrap();
    assert_eq!(r, parse(SMALL.as_bytes(), "s.bvh").unwrap());
}

#[test]
fn round_trip() {
    let r = parse(SMALL.as_bytes(), "s.bvh").unwrap();
    let text = format(&r).unwrap();
    let r2 = parse(text.as_bytes(), "t.bvh").unwrap();
    assert_eq!(r.names, r2.names);
    assert_eq!(r.channels, r2.channels);
    for (a, b) in r.frames.iter().zip(&r2.frames) {
        assert!((a - b).abs() < 1e-6);
    }
}

#[test]
fn float_parser_exact() {
    for s in ["0", "-0.000000", "85.575900", "1.87007e-05", "1e22", "123456789012345678901234", "0.1", ".5", "5.", "+3", "2.2250738585072014e-308", "1E3", "-9.999999999999999e300"] {
        let want: f64 = s.parse().unwrap();
        assert_eq!(number::parse_f64(s.as_bytes()), Some(want), "{s}");
    }
    for s in ["", "-", ".", "e5", "1e", "1.2.3", "abc", "1,5", "0x10", "--1"] {
        assert_eq!(number::parse_f64(s.as_bytes()), None, "{s}");
    }
    for s in ["nan", "inf", "-inf", "1e400", "infinity"] {
        assert!(!number::parse_f64(s.as_bytes()).unwrap().is_finite(), "{s}");
    }
}

#[test]
fn float_parser_matches_std_on_random_values() {
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    for _ in 0..200_000 {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let v = f64::from_bits(x);
        if !v.is_finite() {
            continue;
        }
        let small = (x % 2_000_001) as f64 / 1000.0 - 1000.0;
        for s in [format!("{v}"), format!("{v:e}"), format!("{small:.6}"), format!("{:e}", small / 1e7), format!("{small}")] {
            let want: f64 = s.parse().unwrap();
            assert_eq!(number::parse_f64(s.as_bytes()).map(f64::to_bits), Some(want.to_bits()), "{s}");
        }
    }
}

#[test]
fn errors_have_lines() {
    let cases: Vec<(String, usize)> = vec![
        (String::new(), 1),
        (SMALL.replace("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 3 Zrotation Xrotation"), 10),
        (SMALL.replace("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 2 Zrotation Xrotation Yrotation"), 9),
        (SMALL.replace("-1 -2 -3", "-1 abc -3"), 20),
        (SMALL.replace("-1 -2 -3", "-1 nan -3"), 20),
        (SMALL.replace("-1 -2 -3", "-1 inf -3"), 20),
        (SMALL.replace("Frames: 2", "Frames: 3"), 20),
        (SMALL.replace("Frames: 2", "Frames: 1"), 20),
        (SMALL.replace("\t\tOFFSET 0 10.5 0\n", "\t\tOFSET 0 10.5 0\n"), 8),
        (SMALL.replace("JOINT Spine\n\t{", "JOINT Spine\n"), 8),
        (SMALL[..SMALL.find("MOTION").unwrap()].replacen("}\n", "", 1).to_string(), 14),
        (SMALL.replace(" 8 9\n", " 8\n"), 19),
        (SMALL.replace(" 8 9\n", " 8 9 10\n"), 19),
        // a lone CR inside a name (RawBvh::validate refuses it, so the parser must too)
        (SMALL.replace("JOINT Spine", "JOINT Sp\rine"), 6),
        // a second joint named like the first: refused at its own JOINT line
        (SMALL.replace("JOINT Spine", "JOINT Hips"), 6),
    ];
    for (i, (text, want)) in cases.into_iter().enumerate() {
        let e = parse(text.as_bytes(), "bad.bvh").expect_err(&format!("case {i} should fail"));
        let (line, msg) = line_of(e);
        assert_eq!(line, want, "case {i}: {msg}");
    }
    let (line, _) = line_of(parse(b"HIERARCHY\nROOT \xff\xfe\n", "x").unwrap_err());
    assert_eq!(line, 2);
}

#[test]
fn truncations_never_panic() {
    let b = SMALL.as_bytes();
    for n in 0..b.len() - 1 {
        let _ = parse(&b[..n], "t");
    }
    // every strict prefix that cuts the motion is an error
    let m = SMALL.find("1 2 3").unwrap();
    let last = SMALL.rfind("1e-5").unwrap();
    for n in m..last {
        assert!(parse(&b[..n], "t").is_err(), "prefix {n}");
    }
}

#[test]
fn zero_channels_and_multiple_roots() {
    let t = "HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\nROOT B {\nOFFSET 1 2 3\nCHANNELS 1 Yrotation\nEnd Site\n{\nOFFSET 0 0 1\n}\n}\nMOTION\nFrames: 2\nFrame Time: 0.01\n1.5\n2.5\n";
    let r = parse(t.as_bytes(), "t").unwrap();
    assert_eq!(r.parents, vec![-1, -1]);
    assert_eq!(r.frames, vec![1.5, 2.5]);
    let r2 = parse(format(&r).unwrap().as_bytes(), "t").unwrap();
    assert_eq!(r, r2);
}

#[test]
fn validate_rejects_bad_order() {
    let mut r = parse(SMALL.as_bytes(), "s").unwrap();
    r.frames[3] = f64::NAN;
    assert!(format(&r).is_err());
    let mut r = parse(SMALL.as_bytes(), "s").unwrap();
    r.parents[1] = 1;
    assert!(format(&r).is_err());
}

#[test]
fn write_refuses_overwrite() {
    let dir = std::env::temp_dir().join(format!("ninb_bvh_test_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("a.bvh");
    let _ = std::fs::remove_file(&p);
    let r = parse(SMALL.as_bytes(), "s").unwrap();
    write_file(&r, &p, false).unwrap();
    assert!(write_file(&r, &p, false).is_err());
    write_file(&r, &p, true).unwrap();
    assert_eq!(read_file(&p).unwrap().names, r.names);
    assert!(read_file(&dir).is_err());
    let left: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
    assert_eq!(left.len(), 1, "temp files left behind");
    std::fs::remove_dir_all(&dir).unwrap();
}

fn data_dir() -> std::path::PathBuf {
    match std::env::var_os("NINB_DATA") {
        Some(d) => d.into(),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"),
    }
}

#[test]
fn real_files_parse_and_round_trip() {
    let mut paths: Vec<std::path::PathBuf> = Vec::new();
    for sub in ["bandai/fixtures", "other"] {
        if let Ok(rd) = std::fs::read_dir(data_dir().join(sub)) {
            paths.extend(rd.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|x| x == "bvh")));
        }
    }
    if paths.is_empty() {
        eprintln!("no BVH data found; skipping");
        return;
    }
    paths.sort();
    let all = read_many(&paths).unwrap();
    for (p, r) in paths.iter().zip(&all) {
        let back = parse(format(r).unwrap().as_bytes(), "back").unwrap();
        assert_eq!(r.names, back.names, "{}", p.display());
        assert_eq!(r.channels, back.channels);
        assert_eq!(r.end_sites.iter().map(Option::is_some).collect::<Vec<_>>(),
                   back.end_sites.iter().map(Option::is_some).collect::<Vec<_>>());
        let worst = r.frames.iter().zip(&back.frames).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-4, "{}: {worst}", p.display());
        if p.to_string_lossy().contains("bandai") {
            assert_eq!(r.n_joints(), 22);
            assert_eq!(r.end_sites.iter().filter(|e| **e == Some([0.0; 3])).count(), 5);
        }
    }
}

#[test]
fn duplicate_joint_names_are_refused_naming_both_lines() {
    let e = parse(SMALL.replace("JOINT Spine", "JOINT Hips").as_bytes(), "dup.bvh").unwrap_err();
    let (line, msg) = line_of(e);
    assert_eq!(line, 6);
    assert!(msg.contains("Hips") && msg.contains("line 2"), "{msg}");
    let mut raw = parse(SMALL.as_bytes(), "s.bvh").unwrap();
    raw.names[1] = "Hips".into();
    let msg = format!("{:?}", raw.validate("raw").unwrap_err());
    assert!(msg.contains("both named"), "{msg}");
}
