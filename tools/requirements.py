"""Print pyproject.toml's requirements of the named groups ("core" and extras), one per line,
without mediapipe: `make install` installs mediapipe with --no-deps (its jax is never imported
by Hands), so it cannot let pip resolve egoloc's dependencies, which name mediapipe."""
import sys
import tomllib

project = tomllib.load(open("pyproject.toml", "rb"))["project"]
reqs = []
for group in sys.argv[1:]:
    reqs += project["dependencies"] if group == "core" else project["optional-dependencies"][group]
print("\n".join(r for r in reqs if not r.replace(" ", "").startswith(("mediapipe", "egoloc"))))
