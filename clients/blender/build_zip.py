"""Build the installable Blender add-on zip: ``python clients/blender/build_zip.py [--out DIR]``.

Writes ``DIR/ninb_blender-<version>.zip`` (default DIR: dist/ at the repository root, git-ignored) holding the
``ninb_blender`` package, and prints its path.
"""

import argparse
import ast
import sys
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
PKG = HERE / "ninb_blender"


def version() -> str:
    tree = ast.parse((PKG / "__init__.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "bl_info":
            info = ast.literal_eval(node.value)
            return ".".join(str(x) for x in info["version"])
    raise SystemExit("bl_info not found")


def build(out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"ninb_blender-{version()}.zip"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for f in sorted(PKG.glob("*.py")):
            z.write(f, f"ninb_blender/{f.name}")
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(HERE.parents[1] / "dist"))
    a = ap.parse_args(argv)
    print(build(Path(a.out)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
