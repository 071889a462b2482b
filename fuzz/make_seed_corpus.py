"""Writes the seed corpus for `cargo fuzz run bvh_parse` into fuzz/corpus/bvh_parse:
a few fixtures cut to 3 frames, plus truncated and CRLF copies (never full files)."""

import glob
import os
from pathlib import Path

root = Path(__file__).resolve().parents[1]
data = Path(os.environ.get("NINB_DATA", root.parent / "shared" / "data"))
out = root / "fuzz" / "corpus" / "bvh_parse"
out.mkdir(parents=True, exist_ok=True)
files = sorted(glob.glob(str(data / "bandai" / "fixtures" / "*.bvh")))[:4] + sorted(glob.glob(str(data / "other" / "*.bvh")))[:1]
for i, f in enumerate(files):
    b = Path(f).read_bytes()
    k = b.find(b"MOTION")
    lines = b[k:].split(b"\n")
    small = b[:k] + b"\n".join([b"MOTION", b"Frames: 3", lines[2]] + lines[3:6]) + b"\n"
    (out / f"seed{i}.bvh").write_bytes(small)
    for cut in (len(small) // 3, len(small) // 2, len(small) - 7):
        (out / f"seed{i}_cut{cut}.bvh").write_bytes(small[:cut])
    (out / f"seed{i}_crlf.bvh").write_bytes(small.replace(b"\n", b"\r\n"))
print(f"wrote {len(list(out.iterdir()))} files to {out}")
