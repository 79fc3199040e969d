"""benchmarks/real_dev: the by-eye annotations of real clips pass the project's annotation loader,
and the clip folders benchmarks/real_dev.py builds are clips with those annotations (skipped
where ../shared is absent)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from egoloc.clip import load_annotation, load_clip, parse_annotation
from egoloc.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import real_dev  # noqa: E402

SHARED = ROOT.parent / "shared"
CLIPS = real_dev.load()


@pytest.mark.parametrize("name", sorted(CLIPS))
def test_each_annotation_validates(name):
    entry = CLIPS[name]
    ann = parse_annotation(real_dev.to_annotation(entry), name, entry["num_frames"])
    assert len(ann.interactions) == len(entry["interactions"]) >= 1    # a hold throughout: 0..last
    assert entry["view"] in ("ego", "third")
    for it in entry["interactions"]:
        assert it["hand"] in ("right", "left", None) and it["object"] and it["note"]
    assert real_dev.video_path(entry, SHARED).name == Path(entry["video"]).name


def test_boundary_frames_are_filled_in_and_a_hold_throughout_is_the_whole_clip():
    entry = {"num_frames": 50, "interactions": [
        {"hand": "left", "object": "a", "contact_frame": 30, "separation_frame": None},
        {"hand": "left", "object": "b", "contact_frame": None, "separation_frame": 20},
        {"hand": "right", "object": "c", "contact_frame": None, "separation_frame": None}]}
    ann = real_dev.to_annotation(entry)
    assert [(i["object"], i["contact_frame"], i["separation_frame"]) for i in ann["interactions"]] == \
        [("b", 0, 20), ("c", 0, 49), ("a", 30, 49)]
    assert (ann["contact_frame"], ann["separation_frame"]) == (0, 20)
    assert real_dev.events(entry) == (2, 4)
    parse_annotation(ann, "made up", 50)
    bad = {"num_frames": 50, "interactions": [{"hand": "left", "object": "a", "contact_frame": 10,
                                               "separation_frame": 60}]}
    with pytest.raises(InputError, match="outside the clip"):
        parse_annotation(real_dev.to_annotation(bad), "made up", 50)


def test_built_folders_are_clips_with_these_annotations(tmp_path):
    if not (SHARED / "data" / "real-dev").is_dir():
        pytest.skip("../shared/data/real-dev is absent")
    made = real_dev.build(tmp_path / "build")
    assert {d.name for d in made} == {n for n, e in CLIPS.items() if real_dev.video_path(e).is_file()}
    for d in made:
        entry = CLIPS[d.name]
        clip = load_clip(d)
        assert clip.num_frames == entry["num_frames"]
        assert sum(1 for _ in clip.iter_frames()) == entry["num_frames"]   # decoded, not only probed
        assert (d / "color.mp4").is_symlink()
        ann = load_annotation(clip)
        assert ann is not None and ann.interactions
        want = real_dev.to_annotation(entry)["interactions"]
        assert [(i.hand, i.contact_frame, i.separation_frame) for i in ann.interactions] == \
            [(w["hand"], w["contact_frame"], w["separation_frame"]) for w in want]
    not_annotated = json.loads(real_dev.ANNOTATIONS.read_text())["not_annotated"]
    readme = (SHARED / "data" / "real-dev" / "README.md").read_text()
    for f in sorted((SHARED / "data" / "real-dev").glob("*.mp4")):
        assert f.stem in CLIPS or f.stem in not_annotated, f.name
        assert f.name in readme
