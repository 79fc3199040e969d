"""The `mediapipe` detector: legacy MediaPipe Hands (0.10.21, models ship in the wheel).

Why these choices:
- Tracking mode (static_image_mode=False): the palm detector runs only until a hand is found,
  then landmarks are tracked from frame to frame, which is faster and steadier than detecting
  every frame. Up to two hands are followed so that `--hand right|left|auto` has a choice; a frame
  that tracking misses gets one static-mode "rescue" detection (model_complexity 0, low threshold).
- The second hand is searched for on every `palm_every`-th frame only (default 5): with one hand
  tracked, MediaPipe's own graph runs the palm detector on every frame to look for another one,
  and that search is half of its CPU. A gate in the graph (`gated_graph`) lets the palm detector
  run on the frames this detector allows: every frame while no hand is tracked, every
  `palm_every`-th frame while one is, and again at once on a frame where tracking lost a hand.
  A hand that tracking follows gets the same landmarks; a second hand entering the view is found
  up to palm_every - 1 frames later (0.13 s at 30 FPS). Every 5th frame rather than every 3rd
  saves a tenth of the pass's CPU on an 18 s 960x540 video, at the same detection rates.
- MediaPipe sees the frame downscaled to at most `input_side` pixels (default 480): its palm
  detector works at 192x192 and its landmark model on a 224x224 crop whatever the input, and the
  landmarks come back in normalised coordinates, so they are mapped onto the full frame. On the
  demo clips (960x540, 1440x1080) the detection rates were the same and the landmarks moved by
  1-2 px (median) from full-resolution input, for 16 % less detector CPU.
- MediaPipe assumes a mirrored (selfie) image; an egocentric camera is not mirrored, so its
  "Left" is the wearer's right hand. `handedness` here is always the true hand.
- The mask is the filled convex hull of the 21 landmarks, dilated by a fraction of the palm size
  (landmarks lie on the joint centres, inside the skin outline).
- `auto` picks the hand (right or left) that is present in most frames with the fewest jumps, so
  a hand that flashes into view for two frames never wins over the interacting hand.
- The clip is tracked in chunks of `chunk_frames` (20) frames, each started afresh after one
  warm-up frame (the frame before it), so that two instances on two cores can track alternate
  chunks (motion/stream.py): MediaPipe's landmark model (~15 ms a frame here) is otherwise one
  sequential chain, longer than half the video's duration. The track is the same with one
  thread or several; against one unbroken chain the landmarks are those of a tracker that
  found the hand one frame before (BENCHMARKS.md, the track stage).
"""
from __future__ import annotations

import numpy as np

from .base import HandDetector, HandObservation, mask_centroid
from .._native import muted_stderr, quiet_native_env

FLIP = {"Left": "right", "Right": "left"}   # mirrored-image label -> true egocentric hand
HANDS = ("right", "left")


def palm_size(landmarks: np.ndarray) -> float:
    """Wrist to middle-finger MCP distance, px: a scale that does not change as fingers bend."""
    return float(np.linalg.norm(landmarks[9] - landmarks[0])) or 1.0


def landmarks_mask(landmarks: np.ndarray, shape: tuple[int, int], dilate_frac: float = 0.25) -> np.ndarray:
    """Filled convex hull of the landmarks, dilated by dilate_frac * palm size (bool HxW)."""
    return _hand_mask(landmarks, shape, dilate_frac)[0]


def _hand_mask(landmarks: np.ndarray, shape: tuple[int, int], dilate_frac: float
               ) -> tuple[np.ndarray, np.ndarray | None]:
    """(the mask of `landmarks_mask`, the mean of its pixels or None when empty).

    Drawn inside the hand's bounding box only, and dilated by thresholding a distance transform:
    cv2.dilate with a palm-sized disc costs ~200 ms on a 1440x1080 frame. The centroid comes from
    the box too (moments of a whole 960x540 mask cost 1.5 ms a frame)."""
    import cv2

    h, w = shape
    out = np.zeros((h, w), dtype=bool)
    r = max(0, int(round(dilate_frac * palm_size(landmarks))))
    lo = np.floor(landmarks.min(axis=0)).astype(int) - r - 1
    hi = np.ceil(landmarks.max(axis=0)).astype(int) + r + 2
    x0, y0 = max(lo[0], 0), max(lo[1], 0)
    x1, y1 = min(hi[0], w), min(hi[1], h)
    if x1 <= x0 or y1 <= y0:
        return out, None
    m = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8)
    pts = np.round(landmarks - lo).astype(np.int32)
    cv2.fillConvexPoly(m, cv2.convexHull(pts.reshape(-1, 1, 2)), 1)
    if r >= 1:   # a disc dilation as a distance threshold: O(area), not O(area * r^2)
        m = cv2.distanceTransform(1 - m, cv2.DIST_L2, 3) <= r
    box = out[y0:y1, x0:x1]
    box[...] = m[y0 - lo[1]:y1 - lo[1], x0 - lo[0]:x1 - lo[0]].astype(bool)
    c = mask_centroid(box)
    return out, (None if c is None else c + np.array([x0, y0], dtype=np.float64))


def link_hands(candidates: list[list[HandObservation]], cuts=(), max_skip: int = 5,
               link_scales: float = 1.5) -> tuple[list[list[str]], dict[str, float]]:
    """Give every candidate of every frame a hand ("right"/"left") with the whole clip in view.

    Candidates are linked into tracklets across frames: each tracklet predicts its next position
    from its last step (constant velocity), and each frame's candidates are assigned to the live
    tracklets jointly (minimum total distance, gated at `link_scales` palm sizes, growing across
    at most `max_skip` missing frames), so two hands that cross keep their tracklets. A scene cut
    ends every tracklet. Each tracklet then takes the score-weighted majority of its members'
    per-frame handedness, which absorbs single-frame label flips; a hand that leaves and re-enters
    starts a new tracklet that is named the same way. Returns the per-frame labels and each
    hand's merit (frames plus steady steps, for the "auto" choice)."""
    from scipy.optimize import linear_sum_assignment

    cut_set = {int(c) for c in cuts}
    tracklets: list[dict] = []
    owner: dict[tuple[int, int], int] = {}
    for i, cands in enumerate(candidates):
        if i in cut_set:
            for t in tracklets:
                t["last"] = -10 ** 9          # closed: nothing links across a cut
        live = [k for k, t in enumerate(tracklets) if i - t["last"] <= max_skip + 1]
        matched: set[int] = set()
        if cands and live:
            cost = np.full((len(cands), len(live)), np.inf)
            for j, c in enumerate(cands):
                for m, k in enumerate(live):
                    t = tracklets[k]
                    gap = i - t["last"]
                    pred = t["c"] + t["vel"] * gap
                    d = float(np.linalg.norm(c.centroid_px - pred)) / t["scale"]
                    if d <= link_scales * (1 + 0.5 * (gap - 1)):
                        cost[j, m] = d
            big = 1e6
            rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, big))
            for j, m in zip(rows, cols):
                if np.isfinite(cost[j, m]):
                    _extend(tracklets[live[m]], i, cands[j])
                    owner[(i, j)] = live[m]
                    matched.add(j)
        for j, c in enumerate(cands):
            if j not in matched:
                tracklets.append({"members": [], "last": i, "c": c.centroid_px, "vel": np.zeros(2),
                                  "scale": 1.0, "votes": {}})
                _extend(tracklets[-1], i, c)
                owner[(i, j)] = len(tracklets) - 1
    label = [max(HANDS, key=lambda h: t["votes"].get(h, 0.0)) for t in tracklets]
    merit = {h: 0.0 for h in HANDS}
    for t, lab in zip(tracklets, label):
        merit[lab] += len(t["members"]) + t["steady"]
    labels = [[label[owner[(i, j)]] for j in range(len(cands))] for i, cands in enumerate(candidates)]
    return labels, merit


def split_hands(candidates: list[list[HandObservation]], cuts=(), **kw
                ) -> tuple[dict[str, list[HandObservation | None]], str | None]:
    """Per hand, its best candidate in each frame (None where absent), and the "auto" hand: the
    one with most frames plus steady steps (a step under one palm size; ties -> right)."""
    labels, merit = link_hands(candidates, cuts, **kw)
    per: dict[str, list[HandObservation | None]] = {h: [] for h in HANDS}
    for cands, labs in zip(candidates, labels):
        for h in HANDS:
            mine = [c for c, lab in zip(cands, labs) if lab == h]
            # the observation keeps its own per-frame label: a second split sees the same votes
            per[h].append(max(mine, key=lambda c: c.score) if mine else None)
    auto = max(HANDS, key=lambda h: merit[h]) if any(len(c) for c in candidates) else None
    return per, auto


def choose_hand(candidates: list[list[HandObservation]], hand: str = "auto", cuts=(),
                **kw) -> tuple[list[HandObservation | None], str | None]:
    """One hand per frame: `hand` "right" or "left" keeps that hand, "auto" the one that
    `split_hands` picks. Returns the per-frame choice and the chosen hand."""
    per, auto = split_hands(candidates, cuts, **kw)
    chosen = auto if hand == "auto" else hand
    if chosen is None:
        return [None] * len(candidates), None
    return per[chosen], chosen


def _extend(t: dict, i: int, c: HandObservation) -> None:
    scale = palm_size(c.landmarks) if c.landmarks is not None else max(t["scale"], 1.0)
    if t["members"]:
        step_v = c.centroid_px - t["c"]
        step = float(np.linalg.norm(step_v)) / max(scale, 1.0)
        consecutive = i - t["last"] == 1
        t["steady"] = t.get("steady", 0) + (1 if (consecutive and step < 1.0) else 0)
        t["vel"] = step_v / max(i - t["last"], 1)
    else:
        t["steady"] = 0
    t["members"].append(i)
    t["last"], t["c"], t["scale"] = i, c.centroid_px, scale
    if c.handedness:
        t["votes"][c.handedness] = t["votes"].get(c.handedness, 0.0) + (c.score if np.isfinite(c.score) else 0.5)


class MediapipeDetector(HandDetector):
    name = "mediapipe"
    needs_rgb = True

    def __init__(self, clip=None, hand: str = "auto", *, max_num_hands: int = 2, model_complexity: int = 1,
                 min_detection_confidence: float = 0.5, min_tracking_confidence: float = 0.5,
                 rescue_confidence: float | None = 0.3, dilate_frac: float = 0.25, palm_every: int = 5,
                 input_side: int | None = 480, chunk_frames: int | None = 20):
        if hand not in ("auto", "right", "left", "both"):
            raise ValueError(f"hand must be auto, right, left or both (got {hand!r})")
        if int(palm_every) != palm_every or palm_every < 1:
            raise ValueError(f"palm_every must be a whole number >= 1 (got {palm_every!r})")
        self.palm_every = int(palm_every)
        if input_side is not None and (int(input_side) != input_side or input_side < 64):
            raise ValueError(f"input_side must be None or a whole number >= 64 (got {input_side!r})")
        self.input_side = None if input_side is None else int(input_side)
        if chunk_frames is not None and (int(chunk_frames) != chunk_frames or chunk_frames < 2):
            raise ValueError(f"chunk_frames must be None or a whole number >= 2 (got {chunk_frames!r})")
        self.chunk_frames = None if chunk_frames is None else int(chunk_frames)   # None: one unbroken chain
        self._tracked = 0      # hands the tracker followed in the last frame
        self.hand = hand
        self.cfg = dict(max_num_hands=max_num_hands, model_complexity=model_complexity,
                        min_detection_confidence=min_detection_confidence,
                        min_tracking_confidence=min_tracking_confidence)
        self.rescue_confidence = rescue_confidence
        self.dilate_frac = dilate_frac
        self._tracker = None
        self._rescuer = None
        self._restart = False     # new_scene(): the tracker's graph starts a new run at the next frame
        self.chosen_hand: str | None = None
        self._args = dict(hand=hand, max_num_hands=max_num_hands, model_complexity=model_complexity,
                          min_detection_confidence=min_detection_confidence,
                          min_tracking_confidence=min_tracking_confidence, rescue_confidence=rescue_confidence,
                          dilate_frac=dilate_frac, palm_every=palm_every, input_side=input_side,
                          chunk_frames=chunk_frames)

    def fork(self) -> "MediapipeDetector":   # of the same class (the 3d-rgb variant too)
        """Another instance with the same settings and its own MediaPipe graphs (for a chunk)."""
        return type(self)(**self._args)

    # -- mediapipe objects are built lazily: importing mediapipe costs ~1 s
    def _make(self, static: bool):
        quiet_native_env()
        try:
            from mediapipe.python.solutions import hands as mp_hands
        except ImportError as e:
            from ..errors import missing_dependency

            raise missing_dependency(e, "hand detection on a clip without masks/") from None

        with muted_stderr():
            if static:
                return mp_hands.Hands(static_image_mode=True, max_num_hands=self.cfg["max_num_hands"],
                                      model_complexity=0, min_detection_confidence=self.rescue_confidence)
            if self.palm_every > 1:
                return _GatedHands(self.cfg)
            return mp_hands.Hands(static_image_mode=False, **self.cfg)

    def _input(self, rgb: np.ndarray) -> np.ndarray:
        """What MediaPipe sees: the frame with its longer side at most `input_side` (area-averaged)."""
        h, w = rgb.shape[:2]
        if self.input_side is None or max(h, w) <= self.input_side:
            return np.ascontiguousarray(rgb)
        import cv2

        s = self.input_side / max(h, w)
        return cv2.resize(rgb, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)

    def _track(self, rgb: np.ndarray, index: int):
        """The tracker's result for one frame; the palm detector runs where `palm_every` allows."""
        if self.palm_every <= 1:
            return self._tracker.process(rgb)
        search = self._tracked == 0 or index % self.palm_every == 0
        res = self._tracker.process(rgb, search)
        n = len(res.multi_hand_landmarks or [])
        if not search and n < self._tracked:    # tracking lost a hand: look for it in this frame
            res = self._tracker.process(rgb, True)
            n = len(res.multi_hand_landmarks or [])
        self._tracked = n
        return res

    def _observations(self, result, shape) -> list[HandObservation]:
        h, w = shape
        out = []
        for lms, hd in zip(result.multi_hand_landmarks or [], result.multi_handedness or []):
            pts = np.array([[p.x * w, p.y * h] for p in lms.landmark], dtype=np.float64)
            cls = hd.classification[0]
            m, c = _hand_mask(pts, (h, w), self.dilate_frac)
            if c is None:
                continue
            out.append(HandObservation(mask=m, centroid_px=c, score=float(cls.score), landmarks=pts,
                                       handedness=FLIP.get(cls.label)))
        return _suppress_duplicates(out)

    def detect(self, rgb: np.ndarray, index: int) -> HandObservation:
        if self._tracker is None:
            self._tracker, self._tracked, self._restart = self._make(static=False), 0, False
        shape = rgb.shape[:2]
        small = self._input(rgb)
        with muted_stderr():   # TF-Lite/absl print from their threads during the first frames
            if self._restart:    # the graph's new run starts here, where its log lines are muted
                self._tracker.reset()
                self._restart, self._tracked = False, 0
            res = self._track(small, index)
        cands = self._observations(res, shape)
        if not cands and self.rescue_confidence is not None:
            if self._rescuer is None:
                self._rescuer = self._make(static=True)
            with muted_stderr():
                res = self._rescuer.process(small)
            cands = self._observations(res, shape)
        if not cands:
            return HandObservation()
        best = max(cands, key=lambda c: c.score)
        return HandObservation(mask=best.mask, centroid_px=best.centroid_px, score=best.score,
                               landmarks=best.landmarks, handedness=best.handedness, candidates=cands)

    def new_scene(self) -> None:
        """Landmark tracking would look for the hand where it was in the other scene. The graph
        starts a new run (the same results as a new graph, for about half its first-frame cost:
        the graph is not built again)."""
        self._restart = self._tracker is not None

    def finish(self, observations: list[HandObservation], cuts=()) -> list[HandObservation]:
        chosen, self.chosen_hand = choose_hand([o.candidates for o in observations], self.hand, cuts)
        return [c if c is not None else HandObservation() for c in chosen]

    def finish_hands(self, observations: list[HandObservation], cuts=()):
        per, self.chosen_hand = split_hands([o.candidates for o in observations], cuts)
        return {h: [c if c is not None else HandObservation() for c in obs] for h, obs in per.items()}

    def mask_for(self, clip, track, i, rgb=None):
        lm = getattr(track, "hand_landmarks", None)
        if lm is None or not np.all(np.isfinite(lm[i])):
            return None
        return landmarks_mask(lm[i], (clip.height, clip.width), self.dilate_frac)

    def params(self) -> dict:
        return {"hands": self.name, "hand": self.hand, **self.cfg, "rescue_confidence": self.rescue_confidence,
                "dilate_frac": self.dilate_frac, "palm_every": self.palm_every, "input_side": self.input_side,
                "chunk_frames": self.chunk_frames}

    def close(self) -> None:
        for m in (self._tracker, self._rescuer):
            if m is not None:
                with muted_stderr():
                    m.close()
        self._tracker = self._rescuer = None


def gated_graph():
    """MediaPipe's hand-tracking graph with one more gate before the palm detector, opened by a
    boolean input stream `palm_gate`: the graph's own gate still skips the palm detector when
    max_num_hands hands are tracked, this one lets the caller skip it on other frames too."""
    import os

    import mediapipe
    from mediapipe.framework import calculator_pb2

    path = os.path.join(os.path.dirname(mediapipe.__file__), "modules", "hand_landmark",
                        "hand_landmark_tracking_cpu.binarypb")
    g = calculator_pb2.CalculatorGraphConfig()
    with open(path, "rb") as f:
        g.ParseFromString(f.read())
    gates = [n for n in g.node if n.calculator == "GateCalculator" and list(n.output_stream) == ["palm_detection_image"]]
    if len(gates) != 1:
        raise RuntimeError(f"mediapipe {mediapipe.__version__}: the hand-tracking graph has no single palm "
                           "detection gate (pass palm_every=1)")
    gates[0].output_stream[0] = "palm_detection_image_wanted"
    gate = g.node.add()
    gate.calculator = "GateCalculator"
    gate.input_stream.extend(["palm_detection_image_wanted", "ALLOW:palm_gate"])
    gate.output_stream.append("palm_detection_image")
    g.input_stream.append("PALM_GATE:palm_gate")
    return g


class _GatedHands:
    """mp.solutions.hands.Hands (tracking mode) on `gated_graph`: process(rgb, search)."""

    def __init__(self, cfg: dict):
        from mediapipe.python.solution_base import PacketDataType, SolutionBase

        self._sb = SolutionBase(
            graph_config=gated_graph(),
            side_inputs={"model_complexity": cfg["model_complexity"], "num_hands": cfg["max_num_hands"],
                         "use_prev_landmarks": True},
            calculator_params={
                "palmdetectioncpu__TensorsToDetectionsCalculator.min_score_thresh": cfg["min_detection_confidence"],
                "handlandmarkcpu__ThresholdingCalculator.threshold": cfg["min_tracking_confidence"]},
            outputs=["multi_hand_landmarks", "multi_hand_world_landmarks", "multi_handedness"],
            stream_type_hints={"palm_gate": PacketDataType.BOOL})

    def process(self, rgb: np.ndarray, search: bool = True):
        return self._sb.process(input_data={"image": rgb, "palm_gate": bool(search)})

    def reset(self) -> None:
        self._sb.reset()

    def close(self) -> None:
        self._sb.close()


def _suppress_duplicates(cands: list[HandObservation]) -> list[HandObservation]:
    """MediaPipe sometimes reports one hand twice; keep the higher-scoring of two hands whose
    centroids are within half a palm of each other."""
    keep: list[HandObservation] = []
    for c in sorted(cands, key=lambda c: -c.score):
        if all(np.linalg.norm(c.centroid_px - k.centroid_px) > 0.5 * min(palm_size(c.landmarks), palm_size(k.landmarks))
               for k in keep):
            keep.append(c)
    return keep
