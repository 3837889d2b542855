"""Print the requirements of pyproject.toml (core + the named extras), one per line, so an image
can install its dependencies in a layer of their own before the source is copied in.

    python pyproject_deps.py pyproject.toml services[,cuda] > requirements.txt
"""

import sys
import tomllib


def requirements(pyproject: dict, extras: list[str]) -> list[str]:
    project = pyproject.get("project")
    if not isinstance(project, dict):
        raise SystemExit("pyproject_deps: no [project] table")
    optional = project.get("optional-dependencies", {})
    unknown = [e for e in extras if e not in optional]
    if unknown:
        raise SystemExit(f"pyproject_deps: unknown extras {unknown}; known: {sorted(optional)}")
    out = list(project.get("dependencies", []))
    for extra in extras:
        out += optional[extra]
    return out


def main(argv: list[str]) -> int:
    if len(argv) != 3:
        print(__doc__, file=sys.stderr)
        return 2
    with open(argv[1], "rb") as f:
        data = tomllib.load(f)
    for line in requirements(data, [e for e in argv[2].split(",") if e]):
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
