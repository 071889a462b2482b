//! Hand-written byte scanner for BVH text.

use super::number::{fast_prefix, parse_f64};
use super::{Channel, RawBvh};
use crate::error::{CoreError, Result};

#[inline(always)]
fn is_ws(b: u8) -> bool {
    matches!(b, b' ' | b'\t' | b'\r' | b'\n' | 0x0b | 0x0c)
}

/// A printable, shortened rendering of a token for error messages.
fn show(tok: &[u8]) -> String {
    let s = String::from_utf8_lossy(tok);
    let mut out: String = s.chars().take(40).flat_map(char::escape_debug).collect();
    if s.chars().count() > 40 {
        out.push_str("...");
    }
    format!("'{out}'")
}

#[derive(Clone, Copy)]
struct Tok {
    start: usize,
    end: usize,
    line: usize,
}

struct Lexer<'a> {
    b: &'a [u8],
    pos: usize,
    line: usize,
    file: &'a str,
}

impl<'a> Lexer<'a> {
    fn err(&self, line: usize, message: impl Into<String>) -> CoreError {
        CoreError::Bvh { file: self.file.to_string(), line, message: message.into() }
    }

    /// Line number to report for an error at end of file: the last line
    /// that exists (a final newline does not start a new line).
    fn eof_line(&self) -> usize {
        if self.pos >= self.b.len() && self.b.last() == Some(&b'\n') && self.line > 1 {
            self.line - 1
        } else {
            self.line
        }
    }

    fn skip_ws(&mut self) {
        while self.pos < self.b.len() {
            match self.b[self.pos] {
                b'\n' => {
                    self.line += 1;
                    self.pos += 1;
                }
                c if is_ws(c) => self.pos += 1,
                _ => break,
            }
        }
    }

    fn next(&mut self) -> Option<Tok> {
        self.skip_ws();
        if self.pos >= self.b.len() {
            return None;
        }
        let start = self.pos;
        while self.pos < self.b.len() && !is_ws(self.b[self.pos]) {
            self.pos += 1;
        }
        Some(Tok { start, end: self.pos, line: self.line })
    }

    fn peek(&mut self) -> Option<Tok> {
        let (pos, line) = (self.pos, self.line);
        let t = self.next();
        self.pos = pos;
        self.line = line;
        t
    }

    fn text(&self, t: Tok) -> &'a [u8] {
        &self.b[t.start..t.end]
    }

    /// The next token, or an "unexpected end of file" error saying what was expected.
    fn expect_tok(&mut self, what: &str) -> Result<Tok> {
        match self.next() {
            Some(t) => Ok(t),
            None => Err(self.err(self.eof_line(), format!("unexpected end of file: expected {what}"))),
        }
    }

    /// The rest of the current line (spaces/tabs skipped, trailing whitespace
    /// trimmed); the newline is not consumed.
    fn rest_of_line(&mut self) -> &'a [u8] {
        while self.pos < self.b.len() && matches!(self.b[self.pos], b' ' | b'\t') {
            self.pos += 1;
        }
        let start = self.pos;
        while self.pos < self.b.len() && self.b[self.pos] != b'\n' {
            self.pos += 1;
        }
        let mut end = self.pos;
        while end > start && is_ws(self.b[end - 1]) {
            end -= 1;
        }
        &self.b[start..end]
    }

    fn number(&mut self, what: &str) -> Result<f64> {
        let t = self.expect_tok(what)?;
        let s = self.text(t);
        match parse_f64(s) {
            Some(v) if v.is_finite() => Ok(v),
            Some(_) => Err(self.err(t.line, format!("expected {what}, found non-finite value {}", show(s)))),
            None => Err(self.err(t.line, format!("expected {what}, found {}", show(s)))),
        }
    }
}

fn kw(tok: &[u8], word: &str) -> bool {
    tok.eq_ignore_ascii_case(word.as_bytes())
}

#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Joint,
    EndSite,
}

struct Open {
    kind: Kind,
    joint: usize,
    line: usize,
    offset: Option<[f64; 3]>,
    has_channels: bool,
}

/// Where things were in the text, for errors found after parsing (the
/// Motion builder's): the line of each joint's ROOT/JOINT keyword and of
/// `Frames:`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SourceLines {
    pub joints: Vec<usize>,
    pub frames: usize,
}

/// Parses BVH text. `file` names the source in errors.
pub fn parse(data: &[u8], file: &str) -> Result<RawBvh> {
    parse_with_lines(data, file).map(|(raw, _)| raw)
}

/// [`parse`], also returning the [`SourceLines`].
pub fn parse_with_lines(data: &[u8], file: &str) -> Result<(RawBvh, SourceLines)> {
    let bvh_err = |line: usize, message: String| CoreError::Bvh { file: file.to_string(), line, message };
    if data.is_empty() {
        return Err(bvh_err(1, "empty file: expected HIERARCHY".into()));
    }
    let data = data.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(data);
    if let Err(e) = std::str::from_utf8(data) {
        let at = e.valid_up_to();
        let line = 1 + data[..at].iter().filter(|&&c| c == b'\n').count();
        return Err(bvh_err(
            line,
            format!("invalid UTF-8 at byte {at} (binary data, not BVH text)"),
        ));
    }
    let mut lx = Lexer { b: data, pos: 0, line: 1, file };

    match lx.next() {
        None => return Err(lx.err(lx.eof_line(), "empty file (only whitespace): expected HIERARCHY")),
        Some(t) if kw(lx.text(t), "HIERARCHY") => {}
        Some(t) => {
            return Err(lx.err(t.line, format!("expected HIERARCHY, found {}", show(lx.text(t)))))
        }
    }

    let mut names: Vec<String> = Vec::new();
    let mut parents: Vec<i32> = Vec::new();
    let mut offsets: Vec<[f64; 3]> = Vec::new();
    let mut channels: Vec<Vec<Channel>> = Vec::new();
    let mut end_sites: Vec<Option<[f64; 3]>> = Vec::new();
    let mut stack: Vec<Open> = Vec::new();
    let mut joint_lines: Vec<usize> = Vec::new();
    // joint name -> index: a second joint of the same name would be unreachable by name
    // (Skeleton.index finds the first) and written twice on save
    let mut seen: std::collections::HashMap<String, usize> = std::collections::HashMap::new();

    // ---- hierarchy ----
    let motion_line;
    loop {
        let t = match lx.next() {
            Some(t) => t,
            None => {
                let msg = match stack.last() {
                    Some(o) => format!(
                        "unexpected end of file: missing '}}' closing {} opened at line {}",
                        describe(o, &names),
                        o.line
                    ),
                    None => "unexpected end of file: expected ROOT or MOTION".to_string(),
                };
                return Err(lx.err(lx.eof_line(), msg));
            }
        };
        let s = lx.text(t);
        if stack.is_empty() {
            if kw(s, "MOTION") {
                motion_line = t.line;
                break;
            }
            if !kw(s, "ROOT") {
                let what = if names.is_empty() { "ROOT" } else { "ROOT or MOTION" };
                return Err(lx.err(t.line, format!("expected {what}, found {}", show(s))));
            }
        }
        if kw(s, "ROOT") || kw(s, "JOINT") {
            let is_root = kw(s, "ROOT");
            if is_root && !stack.is_empty() {
                return Err(lx.err(t.line, "ROOT inside another joint (missing '}'?)"));
            }
            if let Some(o) = stack.last() {
                if o.kind == Kind::EndSite {
                    return Err(lx.err(t.line, "JOINT inside an End Site (missing '}'?)"));
                }
            }
            let kwname = if is_root { "ROOT" } else { "JOINT" };
            let mut name = lx.rest_of_line();
            let mut inline_brace = false;
            if name.len() >= 2 && name.ends_with(b"{") && is_ws(name[name.len() - 2]) {
                name = &name[..name.len() - 1];
                while let Some((&last, rest)) = name.split_last() {
                    if is_ws(last) {
                        name = rest;
                    } else {
                        break;
                    }
                }
                inline_brace = true;
            }
            if name.is_empty() || name == b"{" {
                return Err(lx.err(t.line, format!("expected a joint name after {kwname}")));
            }
            // Valid UTF-8 was checked for the whole file.
            let shown = show(name);
            let name = String::from_utf8_lossy(name).into_owned();
            // the rule of RawBvh::validate (a lone CR inside a name passed here before, so
            // load_bvh accepted files whose Motion could not be saved: found by the fuzzer)
            if name.chars().any(|c| c.is_control() || c == '{' || c == '}') {
                return Err(lx.err(t.line, format!("invalid joint name {shown} (contains a control character or brace)")));
            }
            if let Some(&k) = seen.get(&name) {
                return Err(lx.err(
                    t.line,
                    format!("joint name {shown} is used twice (first by the joint at line {})", joint_lines[k]),
                ));
            }
            seen.insert(name.clone(), names.len());
            if !inline_brace {
                let b = lx.expect_tok("'{'")?;
                if lx.text(b) != b"{" {
                    return Err(lx.err(
                        b.line,
                        format!("expected '{{' after {kwname} {name}, found {}", show(lx.text(b))),
                    ));
                }
            }
            let parent = stack.last().map_or(-1, |o| o.joint as i32);
            let j = names.len();
            names.push(name);
            joint_lines.push(t.line);
            parents.push(parent);
            offsets.push([0.0; 3]);
            channels.push(Vec::new());
            end_sites.push(None);
            stack.push(Open { kind: Kind::Joint, joint: j, line: t.line, offset: None, has_channels: false });
        } else if kw(s, "End") {
            let top = stack.last().unwrap(); // non-empty here
            if top.kind == Kind::EndSite {
                return Err(lx.err(t.line, "End Site inside an End Site (missing '}'?)"));
            }
            let j = top.joint;
            let site = lx.expect_tok("'Site' after 'End'")?;
            if !kw(lx.text(site), "Site") {
                return Err(lx.err(site.line, format!("expected 'Site' after 'End', found {}", show(lx.text(site)))));
            }
            if end_sites[j].is_some() || stack.iter().any(|o| o.kind == Kind::EndSite) {
                return Err(lx.err(t.line, format!("joint {} has a second End Site", names[j])));
            }
            // Some exporters put a name after "End Site" (Blender ignores it): skip
            // the rest of the line unless it opens the block.
            let rest = lx.rest_of_line();
            let inline_brace = rest == b"{" || (rest.ends_with(b"{") && rest.len() >= 2 && is_ws(rest[rest.len() - 2]));
            if !inline_brace {
                let b = lx.expect_tok("'{' after End Site")?;
                if lx.text(b) != b"{" {
                    return Err(lx.err(b.line, format!("expected '{{' after End Site, found {}", show(lx.text(b)))));
                }
            }
            stack.push(Open { kind: Kind::EndSite, joint: j, line: t.line, offset: None, has_channels: false });
        } else if kw(s, "OFFSET") {
            let top = stack.last().unwrap();
            if top.offset.is_some() {
                return Err(lx.err(t.line, format!("second OFFSET in {}", describe(top, &names))));
            }
            let x = lx.number("3 numbers after OFFSET")?;
            let y = lx.number("3 numbers after OFFSET")?;
            let z = lx.number("3 numbers after OFFSET")?;
            stack.last_mut().unwrap().offset = Some([x, y, z]);
        } else if kw(s, "CHANNELS") {
            let top = stack.last().unwrap();
            if top.has_channels {
                return Err(lx.err(t.line, format!("second CHANNELS in {}", describe(top, &names))));
            }
            let (kind, j) = (top.kind, top.joint);
            let ct = lx.expect_tok("a channel count after CHANNELS")?;
            let cs = lx.text(ct);
            let count = match cs {
                [d] if (b'0'..=b'6').contains(d) => (d - b'0') as usize,
                _ => {
                    return Err(lx.err(
                        ct.line,
                        format!("expected a channel count 0 to 6 after CHANNELS, found {}", show(cs)),
                    ))
                }
            };
            if kind == Kind::EndSite && count != 0 {
                return Err(lx.err(t.line, "an End Site cannot have channels"));
            }
            let mut list = Vec::with_capacity(count);
            for _ in 0..count {
                let c = match lx.next() {
                    Some(c) => c,
                    None => {
                        return Err(lx.err(
                            lx.eof_line(),
                            format!("unexpected end of file: CHANNELS {count} lists only {} channels", list.len()),
                        ))
                    }
                };
                match Channel::from_name(lx.text(c)) {
                    Some(ch) if list.contains(&ch) => {
                        return Err(lx.err(c.line, format!("channel {} listed twice", ch.name())))
                    }
                    Some(ch) => list.push(ch),
                    None => {
                        let tok = lx.text(c);
                        let structural = [&b"{"[..], b"}", b"JOINT", b"End", b"OFFSET", b"CHANNELS", b"MOTION", b"ROOT"]
                            .iter()
                            .any(|k| tok.eq_ignore_ascii_case(k));
                        let msg = if structural {
                            format!(
                                "CHANNELS {count} lists only {} channel names (found {} next)",
                                list.len(),
                                show(tok)
                            )
                        } else {
                            format!("unknown channel name {} (expected Xposition..Zrotation)", show(tok))
                        };
                        return Err(lx.err(c.line, msg));
                    }
                }
            }
            if let Some(p) = lx.peek() {
                if Channel::from_name(lx.text(p)).is_some() {
                    return Err(lx.err(p.line, format!("CHANNELS {count} lists more than {count} channel names")));
                }
            }
            stack.last_mut().unwrap().has_channels = true;
            if kind == Kind::Joint {
                channels[j] = list;
            }
        } else if s == b"}" {
            let o = stack.pop().unwrap();
            let off = match o.offset {
                Some(off) => off,
                None => {
                    return Err(lx.err(
                        t.line,
                        format!("{} (line {}) has no OFFSET", describe(&o, &names), o.line),
                    ))
                }
            };
            match o.kind {
                Kind::Joint => offsets[o.joint] = off,
                Kind::EndSite => end_sites[o.joint] = Some(off),
            }
        } else if s == b"{" {
            return Err(lx.err(t.line, "unexpected '{'"));
        } else {
            let top = stack.last().unwrap();
            let msg = if Channel::from_name(s).is_some() {
                format!("unexpected channel name {} (wrong CHANNELS count?)", show(s))
            } else if kw(s, "MOTION") {
                format!("MOTION before {} was closed (missing '}}')", describe(top, &names))
            } else {
                format!(
                    "unknown keyword {} in {}: expected OFFSET, CHANNELS, JOINT, End Site or '}}'",
                    show(s),
                    describe(top, &names)
                )
            };
            return Err(lx.err(t.line, msg));
        }
    }
    if names.is_empty() {
        return Err(lx.err(motion_line, "no ROOT joint before MOTION"));
    }

    // ---- motion header ----
    let t = lx.expect_tok("'Frames:'")?;
    let s = lx.text(t);
    let count_tok = if kw(s, "Frames:") {
        lx.expect_tok("a frame count after 'Frames:'")?
    } else if kw(s, "Frames") {
        let c = lx.expect_tok("':' after 'Frames'")?;
        if lx.text(c) != b":" {
            return Err(lx.err(c.line, format!("expected ':' after 'Frames', found {}", show(lx.text(c)))));
        }
        lx.expect_tok("a frame count after 'Frames:'")?
    } else {
        return Err(lx.err(t.line, format!("expected 'Frames:' after MOTION, found {}", show(s))));
    };
    let cs = lx.text(count_tok);
    let n_frames: usize = if !cs.is_empty() && cs.len() <= 15 && cs.iter().all(u8::is_ascii_digit) {
        cs.iter().fold(0usize, |a, &d| a * 10 + (d - b'0') as usize)
    } else {
        return Err(lx.err(count_tok.line, format!("expected a whole frame count after 'Frames:', found {}", show(cs))));
    };

    let t = lx.expect_tok("'Frame Time:'")?;
    if !kw(lx.text(t), "Frame") {
        return Err(lx.err(t.line, format!("expected 'Frame Time:', found {}", show(lx.text(t)))));
    }
    let t2 = lx.expect_tok("'Time:' after 'Frame'")?;
    let s2 = lx.text(t2);
    if !kw(s2, "Time:") {
        if kw(s2, "Time") {
            let c = lx.expect_tok("':' after 'Frame Time'")?;
            if lx.text(c) != b":" {
                return Err(lx.err(c.line, format!("expected ':' after 'Frame Time', found {}", show(lx.text(c)))));
            }
        } else {
            return Err(lx.err(t2.line, format!("expected 'Frame Time:', found 'Frame' {}", show(s2))));
        }
    }
    let frame_time = lx.number("a frame time after 'Frame Time:'")?;
    if frame_time <= 0.0 {
        return Err(lx.err(lx.line, format!("frame time must be > 0, found {frame_time}")));
    }
    let rest = lx.rest_of_line();
    if !rest.is_empty() {
        return Err(lx.err(
            lx.line,
            format!("unexpected text {} after the frame time (frames start on the next line)", show(rest)),
        ));
    }

    // ---- motion data ----
    let n_ch: usize = channels.iter().map(Vec::len).sum();
    let total = n_frames.checked_mul(n_ch).filter(|&v| v <= isize::MAX as usize / 8).ok_or_else(|| {
        lx.err(count_tok.line, format!("Frames: {n_frames} x {n_ch} channels is too large"))
    })?;
    let b = lx.b;
    let mut p = lx.pos;
    let mut line = lx.line;
    if p < b.len() {
        // skip the newline ending the Frame Time line
        p += 1;
        if p < b.len() {
            line += 1;
        }
    }
    let mut frames: Vec<f64> = Vec::with_capacity(total.min((b.len() - p) / 2 + 1));
    let mut found = 0usize;
    let n = b.len();
    while p < n {
        let row_start = frames.len();
        loop {
            while p < n && matches!(b[p], b' ' | b'\t' | b'\r' | 0x0b | 0x0c) {
                p += 1;
            }
            if p >= n || b[p] == b'\n' {
                break;
            }
            if frames.len() - row_start >= n_ch {
                return Err(bvh_err(
                    line,
                    format!("too many values in frame {}: expected {n_ch}", found + 1),
                ));
            }
            // the common case in one pass over the bytes; anything else goes
            // through the token path below (and its error messages)
            if let Some((v, len)) = fast_prefix(&b[p..]) {
                if p + len == n || is_ws(b[p + len]) {
                    frames.push(v);
                    p += len;
                    continue;
                }
            }
            let st = p;
            while p < n && !is_ws(b[p]) {
                p += 1;
            }
            let tok = &b[st..p];
            match parse_f64(tok) {
                Some(v) if v.is_finite() => frames.push(v),
                Some(_) => {
                    return Err(bvh_err(
                        line,
                        format!("non-finite value {} in frame {} (NaN/inf not allowed)", show(tok), found + 1),
                    ))
                }
                None => {
                    return Err(bvh_err(
                        line,
                        format!("expected a number in frame {}, found {}", found + 1, show(tok)),
                    ))
                }
            }
        }
        let k = frames.len() - row_start;
        if k > 0 {
            if k != n_ch {
                return Err(bvh_err(
                    line,
                    format!("frame {} has {k} values, expected {n_ch}", found + 1),
                ));
            }
            found += 1;
            if found > n_frames {
                return Err(bvh_err(
                    line,
                    format!("more frames than 'Frames: {n_frames}' declares"),
                ));
            }
        }
        if p < n {
            p += 1; // '\n'
            if p < n {
                line += 1;
            }
        }
    }
    if n_ch == 0 {
        found = n_frames;
    }
    if found != n_frames {
        return Err(bvh_err(
            line,
            format!("file ends after {found} frames but 'Frames: {n_frames}' declares {n_frames} (truncated?)"),
        ));
    }
    debug_assert_eq!(frames.len(), total);
    let lines = SourceLines { joints: joint_lines, frames: count_tok.line };
    Ok((RawBvh { names, parents, offsets, channels, end_sites, frame_time, n_frames, frames }, lines))
}

fn describe(o: &Open, names: &[String]) -> String {
    match o.kind {
        Kind::Joint => format!("joint {}", names[o.joint]),
        Kind::EndSite => format!("the End Site of {}", names[o.joint]),
    }
}
