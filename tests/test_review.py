"""`egoloc review`: the confidence measure, review.json, the server's security, the export that
`egoloc evaluate` reads, and frames read from a video by timestamp."""
from __future__ import annotations

import csv
import datetime as dt
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from egoloc.localize.confidence import clip_confidence, event_confidence
from egoloc.result import Interaction, LocateResult, Round, Trial
from egoloc.review.store import ReviewError, apply_update, load_output

from review_helpers import ODD_NAMES, Running

EGOLOC = [sys.executable, "-m", "egoloc.cli"]
pytestmark = pytest.mark.xdist_group("review")     # with test_review_browser.py: one review_batch


@pytest.fixture(scope="module")
def batch(review_batch):
    return review_batch


@pytest.fixture
def out(batch, tmp_path):
    """A fresh copy of the batch output (its clips' frames stay where they are)."""
    dst = tmp_path / "out"
    shutil.copytree(batch[1], dst)
    return dst


# ---- confidence ------------------------------------------------------------------------------

def _round(event, frames, **kw):
    return Round(event=event, round=0, grid_frames=frames, **{"answer_ok": True, **kw})


def _trial(c, s, rounds=(), **kw):
    return Trial(contact_frame=c, separation_frame=s, rounds=list(rounds), **kw)


def _result(**kw):
    return LocateResult(**{"status": "ok", **kw})


def test_confidence_rewards_agreement_and_consecutive_grids():
    fine = [_round("contact", [9, 10, 11, 12], vlm_verdict=True), _round("separation", [29, 30, 31, 32])]
    agree = _result(contact_frame=10, separation_frame=30, trials=[_trial(10, 30, fine), _trial(11, 31, fine)])
    spread = _result(contact_frame=10, separation_frame=30, trials=[_trial(10, 30, fine), _trial(25, 31, fine)])
    strided = [_round("contact", [0, 8, 16, 24]), _round("separation", [20, 28, 36, 44])]
    coarse = _result(contact_frame=10, separation_frame=30, trials=[_trial(10, 30, strided), _trial(10, 30, strided)])
    a, b, c = (event_confidence(r, "contact") for r in (agree, spread, coarse))
    assert a.confidence == 1.0 and a.agreement == 1.0 and a.resolution == 1.0 and a.discriminators == 1.0
    assert b.agreement == 0.5 and b.confidence < a.confidence
    assert c.resolution == 0.0 and c.confidence < a.confidence
    assert clip_confidence(spread).confidence == b.confidence   # the clip: its least certain event


def test_confidence_penalises_rejections_failures_and_missing_frames():
    rounds = [_round("contact", [9, 10, 11, 12], vlm_verdict=False, speed_verdict=True),
              _round("contact", [5, 6, 7, 8], error="timeout", answer_ok=False)]
    r = _result(contact_frame=6, separation_frame=None, status="no_separation",
                trials=[_trial(6, None, rounds, contact_status="ok", separation_status="empty")])
    c = event_confidence(r, "contact")
    assert c.discriminators == 0.5 and c.failures == 0.5 and 0 < c.confidence < 0.5
    assert event_confidence(r, "separation").confidence == 0.0
    assert clip_confidence(r).confidence == 0.0
    assert clip_confidence(_result(status="error", contact_frame=3, separation_frame=9)).confidence == 0.0


def test_confidence_per_interaction_of_a_long_recording():
    t = [_trial(10, 20, [_round("contact", [9, 10, 11, 12]), _round("separation", [19, 20, 21, 22])])]
    res = _result(contact_frame=10, separation_frame=20,
                  interactions=[Interaction(hand="right", contact_frame=10, separation_frame=20, trials=t),
                                Interaction(hand="left", contact_frame=50, separation_frame=70, confidence=0.3)])
    cc = clip_confidence(res)
    assert [round(i.confidence, 3) for i in cc.interactions] == [1.0, 0.3]
    assert cc.confidence == 0.3
    assert clip_confidence(_result(interactions=[])).confidence == 0.5
    assert clip_confidence(_result(status="error", interactions=[])).confidence == 0.0


def test_confidence_reads_the_records_a_result_json_reads_back_as(tmp_path):
    """The same numbers from records made in code and from the file they are written to."""
    fine = [_round("contact", [9, 10, 11, 12], vlm_verdict=True, speed_verdict=False),
            _round("separation", [20, 28, 36, 44], strategy={"edge_anchor": 34, "stride": 8})]
    res = _result(contact_frame=10, separation_frame=30, trials=[_trial(10, 30, fine), _trial(12, 40, fine)])
    back = LocateResult.from_dict(json.loads(json.dumps(res.to_dict())))
    a, b = clip_confidence(res), clip_confidence(back)
    assert a.to_dict() == b.to_dict()
    sep = a.interactions[0].events["separation"]
    assert sep.resolution == 0.0 and sep.kinematics == pytest.approx(0.625) and sep.agreement == 0.5
    assert a.interactions[0].events["contact"].discriminators == 0.5


# ---- review.json -----------------------------------------------------------------------------

def test_queue_is_least_certain_first_and_finds_the_clips(out, batch):
    items = load_output(out)
    assert sorted(it.name for it in items) == sorted(ODD_NAMES)
    confs = [it.confidence.confidence for it in items]
    assert confs == sorted(confs)
    assert all(it.source is not None and it.source.parent == batch[0] for it in items)


def test_update_saves_atomically_with_history_and_keeps_the_result(out):
    items = load_output(out)
    it = items[0]
    before = (it.out_dir / "result.json").read_bytes()
    o = it.original[0]
    old = os.umask(0o027)
    try:
        rv = apply_update(it, {"interactions": [{"contact_frame": o.contact_frame + 1,
                                                 "separation_frame": o.separation_frame, "accepted": True}],
                               "note": "hand hidden <b>"}, "ana")
    finally:
        os.umask(old)
    p = it.out_dir / "review.json"
    assert (p.stat().st_mode & 0o777) == 0o640                  # the umask, not mkstemp's 0600
    saved = json.loads(p.read_text())
    assert saved == rv and saved["reviewer"] == "ana" and saved["reviewed"] is True
    assert dt.datetime.fromisoformat(saved["time"]).tzinfo is not None
    assert saved["interactions"][0]["decision"] == "corrected"
    ch = saved["history"][-1]["changes"]
    assert {"interaction": 0, "field": "contact_frame", "from": o.contact_frame, "to": o.contact_frame + 1} in ch
    assert any(c["field"] == "note" and c["to"] == "hand hidden <b>" for c in ch)
    assert (it.out_dir / "result.json").read_bytes() == before
    assert not [q for q in it.out_dir.iterdir() if q.name.endswith(".tmp")]
    # back to the result's frames, then "no interaction": each change is one more history entry
    apply_update(it, {"interactions": [{**o.to_dict(("contact_frame", "separation_frame")), "accepted": True}],
                      "note": "hand hidden <b>"}, "ana")
    rv = apply_update(it, {"interactions": [{**o.to_dict(("contact_frame", "separation_frame")),
                                             "accepted": True, "rejected": True}], "note": ""}, "bo")
    assert [h["reviewer"] for h in rv["history"]] == ["ana", "ana", "bo"]
    assert rv["interactions"][0]["decision"] == "rejected"
    # a reloaded queue sees the saved state
    again = {x.name: x for x in load_output(out)}[it.name]
    assert again.current()[0].rejected is True and again.reviewed()


@pytest.mark.parametrize("row, msg", [
    ({"contact_frame": 30, "separation_frame": 20, "accepted": True}, "after contact"),
    ({"contact_frame": -1, "separation_frame": 20}, "outside"),
    ({"contact_frame": 5, "separation_frame": 10 ** 6}, "outside"),
    ({"contact_frame": "7", "separation_frame": 20}, "whole frame"),
    ({"contact_frame": None, "separation_frame": 20, "accepted": True}, "both frames"),
])
def test_bad_updates_are_refused_and_nothing_is_written(out, row, msg):
    it = load_output(out)[0]
    with pytest.raises(ReviewError, match=msg):
        apply_update(it, {"interactions": [row], "note": ""}, "x")
    assert not (it.out_dir / "review.json").exists()


# ---- the server ------------------------------------------------------------------------------

def test_server_serves_json_and_frames_behind_its_token(out):
    with Running(out) as srv:
        st, data, h = srv.request("GET", "api/clips")
        assert st == 200 and h["Content-Type"] == "application/json"
        assert "script-src 'self'" in h["Content-Security-Policy"] and h["X-Content-Type-Options"] == "nosniff"
        clips = json.loads(data)["clips"]
        assert sorted(c["name"] for c in clips) == sorted(ODD_NAMES)
        assert b"<img" not in data and "\u6f22".encode() not in data     # JSON-escaped (ensure_ascii)
        st, img, h = srv.request("GET", "api/clip/0/frame/3.jpg?w=160")
        assert st == 200 and h["Content-Type"] == "image/jpeg" and img[:2] == b"\xff\xd8"
        import cv2

        dec = cv2.imdecode(np.frombuffer(img, np.uint8), cv2.IMREAD_COLOR)
        assert dec.shape == (120, 160, 3)
        assert srv.request("GET", "api/clip/0/frame/100000.jpg")[0] == 404
        assert srv.request("GET", "api/clip/99/frame/1.jpg")[0] == 404
        st, page, _ = srv.request("GET", "")
        assert st == 200 and b"static/app.js" in page
        assert srv.request("GET", f"/{srv.app.token}", token=False)[0] == 301
        # no token, a wrong token, a token prefix: nothing
        for path in ("/", "/api/clips", f"/{'x' * len(srv.app.token)}/api/clips", f"/{srv.app.token[:-1]}/api/clips"):
            assert srv.request("GET", path, token=False)[0] == 404, path


def test_server_refuses_foreign_hosts_and_origins(out):
    with Running(out) as srv:
        body = {"interactions": [{"contact_frame": 1, "separation_frame": 5, "accepted": True}], "note": ""}
        # DNS rebinding: the right token, but the page's own host name
        assert srv.request("GET", "api/clips", headers={"Host": f"evil.example:{srv.port}"})[0] == 403
        assert srv.request("GET", "api/clips", headers={"Host": f"127.0.0.1:{srv.port % 65535 + 1}"})[0] == 403
        # another site's page in the same browser
        assert srv.request("GET", "api/clips", headers={"Origin": "http://evil.example"})[0] == 403
        assert srv.request("GET", "api/clips", headers={"Sec-Fetch-Site": "cross-site"})[0] == 403
        assert srv.post_review(0, body, Origin="http://evil.example")[0] == 403
        assert srv.post_review(0, body, Origin=f"http://127.0.0.1:{srv.port + 1}")[0] == 403
        assert srv.post_review(0, body, Origin=None)[0] == 403
        st, _, _ = srv.request("POST", "api/clip/0/review", json.dumps(body).encode(),
                               {"Origin": srv.origin, "Content-Type": "text/plain"})
        assert st == 415
        st, _, _ = srv.request("POST", "api/clip/0/review", b"x" * 70000,
                               {"Origin": srv.origin, "Content-Type": "application/json"})
        assert st == 413
        assert not list(out.glob("*/review.json"))
        st, j = srv.post_review(0, body)
        assert st == 200 and j["saved"] and len(list(out.glob("*/review.json"))) == 1
        st, j = srv.post_review(0, {"interactions": [{"contact_frame": 5, "separation_frame": 1}]})
        assert st == 422 and "after contact" in j["error"]
        st, _, _ = srv.request("GET", "api/clips", headers={"Host": f"localhost:{srv.port}"})
        assert st == 200


def test_server_refuses_paths_outside_the_output(out, tmp_path):
    secret = tmp_path / "secret.png"
    secret.write_bytes(b"\x89PNG secret")
    items = load_output(out)
    d = items[0].out_dir
    (d / "evil.png").symlink_to(secret)
    # a clip folder that is a link to a folder outside OUT is not part of the review
    outside = tmp_path / "elsewhere"
    shutil.copytree(items[1].out_dir, outside)
    (out / "linked").symlink_to(outside, target_is_directory=True)
    with Running(out) as srv:
        names = [c["name"] for c in json.loads(srv.request("GET", "api/clips")[1])["clips"]]
        assert len(names) == len(ODD_NAMES)
        i = next(k for k, it in enumerate(srv.app.items) if it.out_dir == d)
        assert srv.request("GET", f"api/clip/{i}/file/speed.png")[0] == 200
        for rel in ("evil.png", "../../secret.png", "..%2F..%2Fsecret.png", "%2e%2e/%2e%2e/secret.png",
                    f"{secret}", "/etc/passwd"):
            st, data, _ = srv.request("GET", f"api/clip/{i}/file/{rel}")
            assert st in (403, 404) and b"secret" not in data, rel
        assert srv.request("GET", f"api/clip/{i}/file/result.json")[0] == 404   # images only


def test_review_json_that_is_a_link_is_not_written_through(out, tmp_path):
    it = load_output(out)[0]
    target = tmp_path / "victim.json"
    target.write_text("{}")
    (it.out_dir / "review.json").symlink_to(target)
    it.review = None
    o = it.original[0]
    with pytest.raises(ReviewError, match="symbolic link"):
        apply_update(it, {"interactions": [{**o.to_dict(("contact_frame", "separation_frame")),
                                            "accepted": True}]}, "x")
    assert target.read_text() == "{}"


# ---- export -> evaluate ----------------------------------------------------------------------

def _csv(p: Path) -> list[dict]:
    with open(p, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_export_is_what_evaluate_reads_as_truth(out, batch, tmp_path):
    items = {it.name: it for it in load_output(out)}
    a, b, c = (items[n] for n in ODD_NAMES)
    oa, ob = a.original[0], b.original[0]
    n = a.num_frames
    new_a = {"contact_frame": max(0, oa.contact_frame - 3), "separation_frame": min(n - 1, oa.separation_frame + 2)}
    apply_update(a, {"interactions": [{**new_a, "accepted": True}], "note": "moved"}, "ana")
    apply_update(b, {"interactions": [{"contact_frame": ob.contact_frame, "separation_frame": ob.separation_frame,
                                       "accepted": True}]}, "ana")
    dest = tmp_path / "export"
    r = subprocess.run(EGOLOC + ["review", str(out), "--export", str(dest)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    for name in ODD_NAMES:
        d = dest / name
        assert (d / "color").is_symlink() and (d / "color").resolve() == (batch[0] / name / "color").resolve()
        assert (d / "depth").is_symlink() and (d / "clip.json").is_symlink()
        assert not (d / "gt").exists()
    ann = {nm: json.loads((dest / nm / "annotation.json").read_text()) for nm in ODD_NAMES}
    assert ann[a.name]["source"] == "review" and ann[a.name]["interactions"][0]["decision"] == "corrected"
    assert ann[b.name]["source"] == "review" and ann[b.name]["interactions"][0]["decision"] == "accepted"
    assert ann[c.name]["source"] == "result" and ann[c.name]["interactions"][0]["source"] == "result"
    rows = _csv(dest / "interactions.csv")
    assert sorted(r["clip"] for r in rows) == sorted(ODD_NAMES)
    ev = tmp_path / "eval"
    r = subprocess.run(EGOLOC + ["evaluate", str(dest), "--out", str(ev), "--methods", "greedy", "--vlm", "heuristic",
                                 "--trials", "1"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    truth = {row["clip"]: (int(row["contact_gt"]), int(row["separation_gt"])) for row in _csv(ev / "per_video.csv")}
    saved = {nm: json.loads((items[nm].out_dir / "review.json").read_text())["interactions"][0]
             for nm in (a.name, b.name)}
    assert truth[a.name] == (saved[a.name]["contact_frame"], saved[a.name]["separation_frame"]) == \
        (new_a["contact_frame"], new_a["separation_frame"])
    assert truth[b.name] == (saved[b.name]["contact_frame"], saved[b.name]["separation_frame"])
    oc = c.original[0]
    assert truth[c.name] == (oc.contact_frame, oc.separation_frame)


def test_export_of_no_interaction_and_of_many_interactions(out, tmp_path):
    items = {it.name: it for it in load_output(out)}
    a = items[ODD_NAMES[0]]
    o = a.original[0]
    apply_update(a, {"interactions": [{**o.to_dict(("contact_frame", "separation_frame")),
                                       "accepted": True, "rejected": True}]}, "ana")
    # a recording with two interactions: the second is rejected, the first moved
    b = items[ODD_NAMES[1]]
    rp = b.out_dir / "result.json"
    res = json.loads(rp.read_text())
    c0, s0 = res["contact_frame"], res["separation_frame"]
    res["interactions"] = [{"hand": "right", "contact_frame": c0, "separation_frame": s0, "status": "ok",
                            "confidence": 0.9},
                           {"hand": "left", "contact_frame": s0 + 2, "separation_frame": s0 + 5, "status": "ok",
                            "confidence": 0.2}]
    rp.write_text(json.dumps(res))
    items = {it.name: it for it in load_output(out)}
    b = items[ODD_NAMES[1]]
    assert b.confidence.confidence <= 0.2 and len(b.original) == 2
    apply_update(b, {"interactions": [{"contact_frame": c0 + 1, "separation_frame": s0, "accepted": True},
                                      {"contact_frame": s0 + 2, "separation_frame": s0 + 5, "accepted": True,
                                       "rejected": True}]}, "ana")
    dest = tmp_path / "export"
    r = subprocess.run(EGOLOC + ["review", str(out), "--export", str(dest)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    none = json.loads((dest / a.name / "annotation.json").read_text())
    assert none["interactions"] == [] and none["contact_frame"] is None and none["separation_frame"] is None
    two = json.loads((dest / b.name / "annotation.json").read_text())
    assert [(x["hand"], x["contact_frame"], x["decision"]) for x in two["interactions"]] == [("right", c0 + 1, "corrected")]
    assert (two["contact_frame"], two["separation_frame"]) == (c0 + 1, s0)
    rows = _csv(dest / "interactions.csv")
    assert [r["clip"] for r in rows].count(a.name) == 0 and [r["clip"] for r in rows].count(b.name) == 1
    row = next(r for r in rows if r["clip"] == b.name)
    assert row["source"] == "review" and row["reviewer"] == "ana" and row["hand"] == "right"
    assert float(row["contact_time_s"]) == pytest.approx((c0 + 1) / b.fps, abs=1e-4)


def test_export_refuses_to_write_inside_the_output_or_over_real_files(out, tmp_path):
    r = subprocess.run(EGOLOC + ["review", str(out), "--export", str(out / "x")], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "inside the output" in r.stderr
    dest = tmp_path / "e"
    name = ODD_NAMES[2]
    (dest / name / "color").mkdir(parents=True)
    r = subprocess.run(EGOLOC + ["review", str(out), "--export", str(dest)], capture_output=True, text=True)
    assert r.returncode == 2 and "not a link" in r.stderr


def test_bad_input_is_one_line_and_status_2(tmp_path):
    for args in (["review", str(tmp_path / "missing"), "--no-browser"],
                 ["review", str(tmp_path), "--no-browser"],
                 ["review", str(tmp_path), "--port", "70000", "--no-browser"]):
        r = subprocess.run(EGOLOC + args, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, (args, r.stderr)


def test_review_command_prints_the_url_and_serves(out):
    p = subprocess.Popen(EGOLOC + ["review", str(out), "--no-browser", "--reviewer", "cli"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        url = p.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:") and url.endswith("/")
        import urllib.request

        with urllib.request.urlopen(url + "api/clips", timeout=20) as r:
            assert json.loads(r.read())["reviewer"] == "cli"
    finally:
        p.terminate()
        p.wait(timeout=20)


# ---- frames from a video ---------------------------------------------------------------------

def test_video_frames_by_timestamp_match_sequential_decoding(tmp_path):
    import cv2

    from egoloc.review.frames import FrameSource, VideoSeeker

    p = tmp_path / "v.mp4"
    w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"mp4v"), 30, (96, 64))
    for i in range(400):
        img = np.full((64, 96, 3), (i * 37) % 256, np.uint8)
        img[:8, :] = [[(i >> k & 1) * 255 for k in range(3)]]
        cv2.putText(img, str(i), (4, 50), 0, 1.0, (255, 255, 255), 2)
        w.write(img)
    w.release()
    cap = cv2.VideoCapture(str(p))
    seq = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        seq.append(cv2.cvtColor(f, cv2.COLOR_BGR2RGB))
    s = VideoSeeker(p, 30.0, len(seq))
    for f in (300, 5, 399, 0, 150, 151):
        got = s.frames(f - 12, f + 12)
        assert sorted(got) == list(range(max(0, f - 12), min(len(seq), f + 13)))
        assert all(np.array_equal(got[i], seq[i]) for i in got), f
    assert s._by_timestamp(250, 260) is not None            # the seek path, not the fallback
    src = FrameSource(p, tmp_path / "cache")
    jpg = src.jpeg(200, 160)
    assert jpg[:2] == b"\xff\xd8" and list((tmp_path / "cache").rglob("0000200.jpg"))


def test_a_single_result_folder_is_reviewed_and_exported(out, tmp_path):
    one = tmp_path / "one"
    shutil.copytree(load_output(out)[0].out_dir, one)
    items = load_output(one)
    assert len(items) == 1 and items[0].out_dir == one.resolve() and items[0].source is not None
    o = items[0].original[0]
    apply_update(items[0], {"interactions": [{"contact_frame": o.contact_frame,
                                              "separation_frame": o.separation_frame - 1}]}, "x")
    assert (one / "review.json").is_file()
    dest = tmp_path / "e"
    r = subprocess.run(EGOLOC + ["review", str(one), "--export", str(dest)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    ann = json.loads((dest / items[0].name / "annotation.json").read_text())
    assert ann["separation_frame"] == o.separation_frame - 1 and ann["source"] == "review"


def test_a_video_clip_is_served_by_timestamp_and_exported_as_a_link(tmp_path):
    import cv2

    from egoloc.clip import load_annotation, load_clip

    video = tmp_path / "videos" / "take 1.mp4"
    video.parent.mkdir()
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 25, (96, 64))
    for i in range(120):
        w.write(np.full((64, 96, 3), i * 2, np.uint8))
    w.release()
    out = tmp_path / "out"
    (out / "take 1").mkdir(parents=True)
    (out / "take 1" / "result.json").write_text(json.dumps(
        {"clip": "take 1", "status": "ok", "contact_frame": 40, "separation_frame": 90, "num_frames": 120,
         "fps": 25.0, "trials": []}))
    (out / "take 1" / "run.json").write_text(json.dumps({"clip_path": str(video)}))
    with Running(out) as srv:
        st, img, _ = srv.request("GET", "api/clip/0/frame/100.jpg?w=160")
        assert st == 200
        import cv2 as _cv

        gray = _cv.imdecode(np.frombuffer(img, np.uint8), _cv.IMREAD_GRAYSCALE)
        assert abs(float(gray.mean()) - 200) < 6                  # frame 100, not its neighbours (+-2 per frame)
        st, _ = srv.post_review(0, {"interactions": [{"contact_frame": 41, "separation_frame": 90, "accepted": True}]})
        assert st == 200
    dest = tmp_path / "export"
    r = subprocess.run(EGOLOC + ["review", str(out), "--export", str(dest)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    link = dest / "take 1" / "color.mp4"
    assert link.is_symlink() and link.resolve() == video.resolve()
    clip = load_clip(dest / "take 1")
    assert clip.num_frames == 120 and load_annotation(clip).contact_frame == 41


def test_moved_clips_are_found_with_data_and_skipped_without(out, batch, tmp_path):
    for rj in [*out.glob("*/run.json"), *out.glob("*/result.json")]:      # both record the clip's path
        d = json.loads(rj.read_text())
        d["clip_path"] = str(tmp_path / "gone" / rj.parent.name)
        rj.write_text(json.dumps(d))
    assert all(it.source is None for it in load_output(out))
    assert all(it.source == batch[0] / it.name for it in load_output(out, data=batch[0]))
    r = subprocess.run(EGOLOC + ["review", str(out), "--export", str(tmp_path / "e")], capture_output=True, text=True)
    assert r.returncode == 0 and r.stderr.count("skipped") == len(ODD_NAMES) and "--data" in r.stderr
    r = subprocess.run(EGOLOC + ["review", str(out), "--data", str(batch[0]), "--export", str(tmp_path / "e2")],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "exported 3 clip(s)" in r.stdout


# ---- hostile bodies, clients that go away, signals, hand-edited review.json --------------------

def test_a_deeply_nested_body_is_a_400_and_the_terminal_stays_quiet(out, capfd):
    deep = b"[" * 30000 + b"]" * 30000          # 60 KB: under the body limit, far past Python's stack
    with Running(out) as srv:
        st, data, _ = srv.request("POST", "api/clip/0/review", deep,
                                  {"Origin": srv.origin, "Content-Type": "application/json"})
        assert st == 400 and json.loads(data) == {"error": "body is not JSON"}
        st, _ = srv.post_review(0, {"interactions": "x"})       # the server still answers
        assert st == 422
    err = capfd.readouterr().err
    assert "Traceback" not in err and "RecursionError" not in err, err


def test_a_client_that_disconnects_leaves_no_traceback(out, capfd):
    import socket
    import struct

    with Running(out) as srv:
        for _ in range(5):   # ask for a frame, then reset the connection before the answer is read
            s = socket.create_connection(("127.0.0.1", srv.port), timeout=20)
            s.sendall(f"GET /{srv.app.token}/api/clip/0/frame/0.jpg?w=800 HTTP/1.1\r\n"
                      f"Host: 127.0.0.1:{srv.port}\r\n\r\n".encode())
            s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            s.close()
        st, _, _ = srv.request("GET", "api/clips")
        assert st == 200
    err = capfd.readouterr().err
    assert "Traceback" not in err and err.count("\n") <= 1, err


def test_a_failing_request_is_one_log_line(out, capfd, monkeypatch):
    from egoloc.review import server

    def boom(self, i, name):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(server._Handler, "_frame", boom)
    with Running(out) as srv:
        with pytest.raises(Exception):      # the connection is closed without an answer
            srv.request("GET", "api/clip/0/frame/0.jpg")
        monkeypatch.setattr(server._Handler, "_frame", lambda self, i, name: 1 / 0)
        with pytest.raises(Exception):
            srv.request("GET", "api/clip/0/frame/0.jpg")
        assert srv.request("GET", "api/clips")[0] == 200
    err = capfd.readouterr().err
    assert "Traceback" not in err, err
    assert err.count("\n") == 1 and "ZeroDivisionError" in err and "BrokenPipe" not in err, err


@pytest.mark.parametrize("sig, rc", [("SIGTERM", 143), ("SIGINT", 130)])
def test_a_signal_stops_the_review_server_with_its_exit_status(out, sig, rc):
    import signal

    p = subprocess.Popen(EGOLOC + ["review", str(out), "--no-browser"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().startswith("http://127.0.0.1:")
        p.send_signal(getattr(signal, sig))
        _, err = p.communicate(timeout=30)
    finally:
        p.kill()
    assert p.returncode == rc, err
    assert "Traceback" not in err and err.count("egoloc: ") == 1, err


@pytest.mark.parametrize("edit, msg", [
    (lambda r: r["interactions"][0].update(contact_frame=500, separation_frame=9000),
     "interaction 0: contact frame 500 is outside the clip's frames 0.."),
    (lambda r: r["interactions"][0].update(separation_frame=r["interactions"][0]["contact_frame"]),
     "interaction 0: separation ("),
    (lambda r: r["interactions"][0].update(contact_frame="7"), "interaction 0: contact frame must be a whole"),
    (lambda r: r.update(interactions={"0": 1}), "interactions must be a list"),
    (lambda r: r["interactions"].__setitem__(0, 3), "interaction 0 must be an object"),
])
def test_a_hand_edited_review_json_is_checked_on_load(out, tmp_path, edit, msg):
    items = load_output(out)
    it = items[0]
    rows = [r.to_dict() for r in it.current()]
    rows[0].update(accepted=True)
    apply_update(it, {"interactions": rows}, "me")
    rp = it.out_dir / "review.json"
    rv = json.loads(rp.read_text())
    edit(rv)
    rp.write_text(json.dumps(rv))
    for args in (["review", str(out), "--export", str(tmp_path / "e")], ["review", str(out), "--no-browser"]):
        r = subprocess.run(EGOLOC + args, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
        assert r.stderr.startswith(f"egoloc: error: {rp}: {msg}"), r.stderr
    assert not (tmp_path / "e").exists()
