"""Generate the Python code of proto/ into hetslam.transport.proto_gen (checked in).

protoc comes from grpcio-tools (the `dev` extra). protoc writes `from hetslam import common_pb2`
for `import "hetslam/common.proto"`; the package that holds the generated modules is
hetslam.transport.proto_gen, so those imports are rewritten to point there.

    python -m hetslam.transport.proto_build          # regenerate in place
"""

from __future__ import annotations

import re
import shutil
import sys
import tempfile
from pathlib import Path

from hetslam.errors import HetslamError

REPO_ROOT = Path(__file__).resolve().parents[3]
PROTO_ROOT = REPO_ROOT / "proto"
GENERATED_DIR = Path(__file__).resolve().parent / "proto_gen"
GENERATED_PACKAGE = "hetslam.transport.proto_gen"
_IMPORT_RE = re.compile(r"^from hetslam import (\w+_pb2)", re.MULTILINE)
_MODULE_RE = re.compile(r"'hetslam\.(\w+_pb2)'")  # the module name protoc records for its classes


class ProtoBuildError(HetslamError):
    """protoc is missing or rejected a schema."""


def proto_files(proto_root: Path = PROTO_ROOT) -> list[Path]:
    files = sorted((proto_root / "hetslam").glob("*.proto"))
    if not files:
        raise ProtoBuildError(f"no .proto files under {proto_root / 'hetslam'}")
    return files


def generate(out_dir: Path, proto_root: Path = PROTO_ROOT) -> list[Path]:
    """Run protoc on every schema; write <name>_pb2.py and .pyi into out_dir. -> written paths."""
    try:
        from grpc_tools import protoc
    except ImportError as exc:
        raise ProtoBuildError("grpcio-tools is not installed (pip install -e '.[dev]')") from exc
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    with tempfile.TemporaryDirectory() as tmp:
        args = ["protoc", f"-I{proto_root}", f"--python_out={tmp}", f"--pyi_out={tmp}"]
        args += [str(f.relative_to(proto_root)) for f in proto_files(proto_root)]
        rc = protoc.main(args)
        if rc != 0:
            raise ProtoBuildError(f"protoc failed (exit {rc}) on {proto_root}")
        for src in sorted((Path(tmp) / "hetslam").iterdir()):
            text = _IMPORT_RE.sub(rf"from {GENERATED_PACKAGE} import \1", src.read_text())
            text = _MODULE_RE.sub(rf"'{GENERATED_PACKAGE}.\1'", text)
            dst = out_dir / src.name
            dst.write_text(text)
            written.append(dst)
    return written


def main() -> int:
    tmp = Path(tempfile.mkdtemp())
    try:
        generated = generate(tmp)
        for old in GENERATED_DIR.glob("*_pb2.py*"):
            old.unlink()
        for path in generated:
            shutil.copy(path, GENERATED_DIR / path.name)
    finally:
        shutil.rmtree(tmp)
    print(f"generated {len(generated)} files into {GENERATED_DIR}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
