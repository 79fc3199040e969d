"""Print pyproject.toml's requirements of the named groups ("core" and extras), one per line,
without mediapipe and the jax pins: `make install` installs mediapipe with --no-deps (its jax is
never imported by Hands), so it cannot let pip resolve egoloc's dependencies, which name
mediapipe; jax, jaxlib and ml-dtypes are listed in pyproject.toml only so that a plain
`pip install .` picks mediapipe's jax at once instead of trying each newer release."""
import re
import sys
import tomllib

SKIP = ("mediapipe", "egoloc", "jax", "jaxlib", "ml-dtypes")

project = tomllib.load(open("pyproject.toml", "rb"))["project"]
reqs = []
for group in sys.argv[1:]:
    reqs += project["dependencies"] if group == "core" else project["optional-dependencies"][group]


def name(req: str) -> str:
    return re.match(r"\s*([A-Za-z0-9._-]+)", req).group(1).lower().replace("_", "-")


print("\n".join(r for r in reqs if name(r) not in SKIP))
