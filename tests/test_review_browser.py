"""The review page in a real browser (headless Chromium driven by Playwright): a person goes through
a 20-clip batch with the keyboard (and a few clicks), and what review.json holds afterwards is
exactly what they did. Skipped, with the reason, where Playwright or Chromium is missing."""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from review_helpers import Running, replicate

sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install -e '.[test]')")
CHROMIUM = next((p for p in (shutil.which("chromium"), shutil.which("chromium-browser"), "/usr/bin/chromium")
                 if p and Path(p).exists()), None)
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync"]
pytestmark = [pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (make system-deps)"),
              pytest.mark.timeout(600),
              pytest.mark.xdist_group("review")]     # with test_review.py: one review_batch


@pytest.fixture(scope="module")
def batch20(review_batch, tmp_path_factory):
    root = tmp_path_factory.mktemp("review20")
    names = replicate(review_batch[1], root / "out20", 20)
    return root / "out20", names


@pytest.fixture
def browser():
    with sync_api.sync_playwright() as p:
        try:
            b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        except Exception as e:  # a Chromium that cannot start here (missing libraries, sandbox)
            pytest.skip(f"chromium at {CHROMIUM} does not start: {str(e).splitlines()[0]}")
        yield b
        b.close()


def _wait_saved(page):
    # expect(), not wait_for_function(): the page's CSP forbids evaluating strings, rightly
    sync_api.expect(page.locator("#saved")).to_have_text("saved", timeout=20000)


def test_keyboard_review_of_a_20_clip_batch(batch20, browser, tmp_path):
    out, names = batch20
    problems: list[str] = []
    with Running(out, reviewer="kb") as srv:
        page = browser.new_page(viewport={"width": 1280, "height": 860})
        page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
        page.on("dialog", lambda d: (problems.append(f"dialog: {d.message}"), d.dismiss()))
        page.goto(srv.url)
        page.wait_for_selector("body[data-ready='1']", timeout=20000)
        # odd names are shown as text, never as markup
        rows = page.locator("#rows td.name").all_inner_texts()
        assert sorted(rows) == sorted(names)
        assert page.locator("#rows img, img[src='x']").count() == 0
        by_name = {it.name: it for it in srv.app.items}
        expect: dict[str, dict] = {}
        for step in range(len(names)):
            name = page.locator("#clipname").inner_text()
            assert name not in expect, f"{name} shown twice"
            o = by_name[name].original[0]
            c, s = o.contact_frame, o.separation_frame
            case = step % 6
            if case == 0:                                  # contact two frames later
                page.keyboard.press("ArrowRight")
                page.keyboard.press("ArrowRight")
                want = {"contact_frame": c + 2, "separation_frame": s, "decision": "corrected"}
            elif case == 1:                                # separation ten frames earlier
                page.keyboard.press("s")
                page.keyboard.press("Shift+ArrowLeft")
                want = {"contact_frame": c, "separation_frame": s - 10, "decision": "corrected"}
            elif case == 2:                                # no interaction
                page.keyboard.press("x")
                want = {"contact_frame": c, "separation_frame": s, "rejected": True, "decision": "rejected"}
            elif case == 3:                                # type a frame
                page.keyboard.press("g")
                page.keyboard.type(str(c - 1))
                page.keyboard.press("Enter")
                want = {"contact_frame": c - 1, "separation_frame": s, "decision": "corrected"}
            elif case == 4:                                # a note, then accept as found
                page.keyboard.press("m")
                page.keyboard.type(f"checked <{step}> \u00e9")
                page.keyboard.press("Escape")
                want = {"contact_frame": c, "separation_frame": s, "decision": "accepted", "note": f"checked <{step}> \u00e9"}
            else:                                          # click a thumbnail of the contact strip, then +10 -1
                page.locator(f".event[data-event='contact'] .thumb[data-frame='{c - 2}']").click()
                page.keyboard.press("e")
                page.keyboard.press("Shift+ArrowRight")
                page.keyboard.press("h")
                last = json.loads((by_name[name].out_dir / "result.json").read_text())["num_frames"] - 1
                want = {"contact_frame": c - 2, "separation_frame": min(s + 10, last) - 1,   # +10 stops at the end
                        "decision": "corrected"}
            expect[name] = want
            page.keyboard.press("Enter")
            if step + 1 < len(names):
                sync_api.expect(page.locator("#clipname")).not_to_have_text(name, timeout=20000)
            _wait_saved(page)
        sync_api.expect(page.locator("#progress")).to_have_text("20/20 reviewed", timeout=20000)
        shot = os.environ.get("EGOLOC_REVIEW_SCREENSHOT")
        page.keyboard.press("k")
        page.wait_for_timeout(300)
        page.screenshot(path=shot or str(tmp_path / "review.png"))
        assert not problems, problems
    assert len(expect) == 20
    for name, want in expect.items():
        rv = json.loads((by_name[name].out_dir / "review.json").read_text())
        got = rv["interactions"][0]
        assert rv["reviewer"] == "kb" and rv["reviewed"] is True, name
        for k in ("contact_frame", "separation_frame", "decision"):
            assert got[k] == want[k], (name, k, got, want)
        assert got["rejected"] is bool(want.get("rejected"))
        assert rv["note"] == want.get("note", "")
        assert rv["history"] and all(h["reviewer"] == "kb" for h in rv["history"])
    # the originals are untouched
    for it in srv.app.items:
        assert json.loads((it.out_dir / "result.json").read_text())["contact_frame"] == it.original[0].contact_frame


def test_a_refused_correction_is_shown_and_not_saved(batch20, browser, tmp_path):
    out = tmp_path / "o"
    shutil.copytree(batch20[0], out, ignore=shutil.ignore_patterns("review.json"))
    with Running(out, reviewer="kb") as srv:
        page = browser.new_page()
        page.goto(srv.url)
        page.wait_for_selector("body[data-ready='1']", timeout=20000)
        name = page.locator("#clipname").inner_text()
        it = next(x for x in srv.app.items if x.name == name)
        o = it.original[0]
        page.keyboard.press("g")
        page.keyboard.type(str(o.separation_frame + 1))     # a contact after the separation
        page.keyboard.press("Enter")
        assert "before separation" in page.locator("#message").inner_text()
        assert not (it.out_dir / "review.json").exists()
        page.keyboard.press("u")                               # nothing to undo: still nothing written
        page.wait_for_timeout(200)
        assert not (it.out_dir / "review.json").exists()


def test_each_interaction_of_a_recording_is_reviewed_in_turn(batch20, browser, tmp_path):
    src = sorted(p for p in batch20[0].iterdir() if (p / "result.json").is_file())[:2]
    out = tmp_path / "o"
    for p in src:
        shutil.copytree(p, out / p.name, ignore=shutil.ignore_patterns("review.json"))
    rp = out / src[0].name / "result.json"
    res = json.loads(rp.read_text())
    c, s = res["contact_frame"], res["separation_frame"]
    res["interactions"] = [{"hand": "right", "contact_frame": c, "separation_frame": s, "status": "ok", "confidence": 0.4},
                           {"hand": "left", "contact_frame": s + 2, "separation_frame": s + 6, "status": "ok",
                            "confidence": 0.1}]
    n = res["num_frames"]
    res["hand_speed"] = {"right": [0.1] * n, "left": [0.2 if k % 2 else 0.0 for k in range(n)]}   # tell them apart
    res["cuts"] = [{"frame": n // 2, "time_s": 1.0}]
    rp.write_text(json.dumps(res))

    def plot_shows(hand, contact, separation):
        """The speed plot draws this hand's curve and this interaction's frames as they stand now."""
        plot = page.locator("#speedplot")
        sync_api.expect(plot).to_have_attribute("data-curve", hand)
        sync_api.expect(plot).to_have_attribute("data-contact", str(contact))
        sync_api.expect(plot).to_have_attribute("data-separation", str(separation))
        span = page.locator("#speedplot #plotspan")
        assert (span.get_attribute("data-contact"), span.get_attribute("data-separation")) == (str(contact), str(separation))
        assert page.locator(f"#speedplot line.cur[data-event='contact'][data-frame='{contact}']").count() == 1
        assert page.locator(f"#speedplot line.cut[data-frame='{n // 2}']").count() == 1

    with Running(out, reviewer="kb") as srv:
        page = browser.new_page(viewport={"width": 1280, "height": 860})
        page.goto(srv.url)
        page.wait_for_selector("body[data-ready='1']", timeout=20000)
        sync_api.expect(page.locator("#clipname")).to_have_text(src[0].name)   # the least certain first
        assert page.locator("#inters button").count() == 2
        plot_shows("right", c, s)
        page.keyboard.press("ArrowLeft")                 # interaction 1: contact one frame earlier
        plot_shows("right", c - 1, s)                    # the plot follows the correction
        assert page.locator(f"#speedplot line.orig[data-event='contact'][data-frame='{c}']").count() == 1
        page.keyboard.press("Enter")                     # -> interaction 2 of the same clip
        sync_api.expect(page.locator("#inters button.sel")).to_contain_text("#2")
        plot_shows("left", s + 2, s + 6)                 # ... and the second interaction, its own hand
        page.keyboard.press("ArrowRight")                # its contact one frame later: the plot follows
        plot_shows("left", s + 3, s + 6)
        page.keyboard.press("u")                         # back to the result's frame
        plot_shows("left", s + 2, s + 6)
        page.keyboard.press("x")                         # interaction 2 is not one
        page.keyboard.press("Enter")                     # -> the next clip
        sync_api.expect(page.locator("#clipname")).to_have_text(src[1].name)
        _wait_saved(page)
    rv = json.loads((out / src[0].name / "review.json").read_text())
    got = [(r["hand"], r["contact_frame"], r["decision"]) for r in rv["interactions"]]
    assert got == [("right", c - 1, "corrected"), ("left", s + 2, "rejected")] and rv["reviewed"] is True


def test_frames_that_have_not_arrived_keep_their_boxes_and_nothing_is_404(review_batch, tmp_path, browser):
    """While the frames load (here: held back), each thumbnail is a grey box of a frame's shape
    with its number inside it, below the event's heading; the page's own requests (the favicon
    included) are never answered 404."""
    out = Path(shutil.copytree(review_batch[1], tmp_path / "out"))    # the batch as located
    statuses: list[tuple[int, str]] = []
    held: list = []
    with Running(out, reviewer="ph") as srv:
        page = browser.new_page(viewport={"width": 1280, "height": 860})
        page.on("response", lambda r: statuses.append((r.status, r.url)))
        page.route("**/frame/**", lambda route: held.append(route))        # never answered until the end
        page.goto(srv.url)
        page.wait_for_selector("body[data-ready='1']", timeout=20000)
        page.wait_for_selector(".event[data-event='contact'] .thumb[data-frame]", timeout=20000)
        head = page.locator(".event[data-event='contact'] .evhead").bounding_box()
        thumbs = page.locator(".event[data-event='contact'] .thumb[data-frame]")
        assert thumbs.count() >= 3
        for k in range(thumbs.count()):
            box = thumbs.nth(k).bounding_box()
            label = thumbs.nth(k).locator("span").bounding_box()
            assert box["height"] >= 0.6 * box["width"] > 10, box                    # 4:3 until a frame arrives
            assert box["y"] >= head["y"] + head["height"] - 1                        # below the heading
            assert box["y"] <= label["y"] and label["y"] + label["height"] <= box["y"] + box["height"] + 1
        assert held, "the page asked for no frames"
        for route in held:
            route.continue_()
        page.wait_for_timeout(500)
    assert statuses and not [s for s in statuses if s[0] == 404], statuses
