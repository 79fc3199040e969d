"""The `grounded-sam` hand detector (the paper's): Grounding DINO boxes for the text "hand", then
SAM masks inside the boxes, both through `transformers` from local directories (the `hf` extra).

Spec: `--hands grounded-sam:DINO_DIR,SAM_DIR[,box=0.3,text=0.25,batch=8,min_box=0.001,max_box=0.5,device=cuda]`. Each directory is what `save_pretrained` writes
(config.json, weights, preprocessor/tokenizer files), e.g. a snapshot of
IDEA-Research/grounding-dino-tiny and facebook/sam-vit-base that the user downloaded beforehand.
Nothing is ever downloaded at run time (`local_files_only=True`); a missing or incomplete
directory is a one-line InputError naming it.

Which mask is "the hand" (one per frame):
1. Grounding DINO with the prompt "hand." keeps boxes whose score is at least `box_threshold`
   (0.3, the Grounded-SAM default) and whose "hand" phrase score is at least `text_threshold`
   (0.25);
2. a box is *plausible* when its area is between `min_box_frac` (0.1 %) and `max_box_frac` (50 %)
   of the image (tiny boxes are fingertips or noise, huge ones are "the whole table"); the
   `max_candidates` (2) highest-scoring plausible boxes go to SAM, all in one call per batch of
   frames (the image embedding is computed once per frame);
3. for each box SAM proposes three masks; the one with the best predicted IoU is kept, restricted
   to its box (SAM may leak outside), and dropped when it fills less than `min_fill` (10 %) of it;
4. the frame's hand is the **largest** surviving mask (in egocentric video the interacting hand is
   the nearest, hence largest, hand; the paper also takes one hand per frame); its score is the
   DINO box score. Every surviving mask is a candidate, so the motion stage removes all hands from
   the background when it registers camera motion.

Batched: frames are read ahead from the clip in batches of `batch_size` (8), so Grounding DINO
and SAM each run once per batch; a frame asked for out of order is run alone. CUDA is used when
torch sees a GPU (fp32), else the CPU.
"""
from __future__ import annotations


import numpy as np

from ..errors import InputError
from ..hfmodels import dir_fingerprint, model_dir, require_hf, torch_device
from .base import HandDetector, HandObservation, mask_centroid

PROMPT = "hand."
_LOADED: dict[tuple, tuple] = {}   # (dino dir, sam dir, device) -> loaded models and processors


SPEC_OPTIONS = {"box": "box_threshold", "text": "text_threshold", "batch": "batch_size",
                "min_box": "min_box_frac", "max_box": "max_box_frac", "device": "device"}


def parse_spec(arg: str | None) -> tuple[str, str, dict]:
    """"DINO_DIR,SAM_DIR[,box=0.3,text=0.25,batch=8,min_box=0.001,max_box=0.5,device=cuda]"."""
    parts = [s.strip() for s in str(arg or "").split(",")]
    if len(parts) < 2 or not parts[0] or not parts[1] or "=" in parts[0] or "=" in parts[1]:
        raise InputError(f"--hands grounded-sam needs two local model directories: "
                         f"grounded-sam:DINO_DIR,SAM_DIR[,box=0.3,text=0.25] (got {arg!r})")
    opts: dict = {}
    for kv in parts[2:]:
        k, sep, v = kv.partition("=")
        if not sep or k not in SPEC_OPTIONS:
            raise InputError(f"grounded-sam option {kv!r} is not one of {', '.join(k + '=' for k in SPEC_OPTIONS)}")
        if k == "device":
            opts[SPEC_OPTIONS[k]] = v
            continue
        try:
            opts[SPEC_OPTIONS[k]] = int(v) if k == "batch" else float(v)
        except ValueError:
            raise InputError(f"grounded-sam option {k}= needs a number (got {v!r})")
    return parts[0], parts[1], opts


class GroundedSamDetector(HandDetector):
    name = "grounded-sam"
    needs_rgb = True

    def __init__(self, clip=None, hand: str = "auto", *, spec: str | None = None, dino_dir: str | None = None,
                 sam_dir: str | None = None, box_threshold: float = 0.3, text_threshold: float = 0.25,
                 min_box_frac: float = 0.001, max_box_frac: float = 0.5, min_fill: float = 0.1,
                 max_candidates: int = 2, batch_size: int = 8, device: str | None = None, prompt: str = PROMPT,
                 **_ignored):
        if spec is not None:
            dino_dir, sam_dir, opts = parse_spec(spec)
            box_threshold = opts.get("box_threshold", box_threshold)
            text_threshold = opts.get("text_threshold", text_threshold)
            batch_size = opts.get("batch_size", batch_size)
            min_box_frac = opts.get("min_box_frac", min_box_frac)
            max_box_frac = opts.get("max_box_frac", max_box_frac)
            device = opts.get("device", device)
        if not dino_dir or not sam_dir:
            raise InputError("--hands grounded-sam needs grounded-sam:DINO_DIR,SAM_DIR")
        for v, what in ((box_threshold, "box"), (text_threshold, "text")):
            if not 0.0 <= float(v) <= 1.0:
                raise InputError(f"grounded-sam {what} threshold must be in [0, 1] (got {v})")
        if int(batch_size) < 1 or int(max_candidates) < 1:
            raise InputError("grounded-sam batch size and candidates must be at least 1")
        require_hf()
        self.dino_dir = model_dir(dino_dir, "Grounding DINO")
        self.sam_dir = model_dir(sam_dir, "SAM")
        self.clip = clip
        self.hand = hand   # one hand per frame (the largest); left/right are not told apart
        self.box_threshold, self.text_threshold = float(box_threshold), float(text_threshold)
        self.min_box_frac, self.max_box_frac = float(min_box_frac), float(max_box_frac)
        self.min_fill, self.max_candidates = float(min_fill), int(max_candidates)
        self.batch_size, self.prompt = int(batch_size), prompt
        self.device = torch_device(device)
        self._models = None
        self._ahead: dict[int, HandObservation] = {}
        self._it = None
        self._next = None   # the index the read-ahead iterator yields next

    # ---- models (loaded on first use: ~seconds for real weights) -------------------------------
    def _load(self):
        key = (str(self.dino_dir.resolve()), str(self.sam_dir.resolve()), self.device)
        if self._models is None and key in _LOADED:
            self._models = _LOADED[key]
        if self._models is None:
            from transformers import AutoProcessor, GroundingDinoForObjectDetection, SamModel, SamProcessor

            try:
                dino = GroundingDinoForObjectDetection.from_pretrained(self.dino_dir, local_files_only=True)
                dproc = AutoProcessor.from_pretrained(self.dino_dir, local_files_only=True, use_fast=False)
            except (OSError, ValueError) as e:
                raise InputError(f"{self.dino_dir}: cannot load Grounding DINO ({' '.join(str(e).split())[:200]})")
            try:
                sam = SamModel.from_pretrained(self.sam_dir, local_files_only=True)
                sproc = SamProcessor.from_pretrained(self.sam_dir, local_files_only=True)
            except (OSError, ValueError) as e:
                raise InputError(f"{self.sam_dir}: cannot load SAM ({' '.join(str(e).split())[:200]})")
            self._models = (dino.to(self.device).eval(), dproc, sam.to(self.device).eval(), sproc)
            _LOADED.clear()   # keep one loaded pair: frame_mask() rebuilds detectors per frame
            _LOADED[key] = self._models
        return self._models

    # ---- detection -----------------------------------------------------------------------------
    def boxes(self, frames: list[np.ndarray]) -> list[list[tuple[np.ndarray, float]]]:
        """Per frame: plausible (box xyxy px, score) pairs, best first, at most max_candidates."""
        import torch

        dino, dproc, _, _ = self._load()
        inp = dproc(images=list(frames), text=[self.prompt] * len(frames), return_tensors="pt").to(self.device)
        with torch.no_grad():
            out = dino(**inp)
        sizes = [f.shape[:2] for f in frames]
        res = dproc.post_process_grounded_object_detection(out, inp["input_ids"], threshold=self.box_threshold,
                                                           text_threshold=self.text_threshold, target_sizes=sizes)
        per = []
        for (h, w), r in zip(sizes, res):
            labels = r["text_labels"] if "text_labels" in r else r.get("labels", [])
            keep = []
            for b, s, lab in zip(r["boxes"].cpu().numpy(), r["scores"].cpu().numpy(), labels):
                if "hand" not in str(lab):
                    continue
                b = np.clip(b.astype(np.float64), [0, 0, 0, 0], [w, h, w, h])
                frac = max(0.0, b[2] - b[0]) * max(0.0, b[3] - b[1]) / float(w * h)
                if self.min_box_frac <= frac <= self.max_box_frac:
                    keep.append((b, float(s)))
            keep.sort(key=lambda t: -t[1])
            per.append(keep[:self.max_candidates])
        return per

    def masks(self, frames: list[np.ndarray], boxes: list[list[tuple[np.ndarray, float]]]) -> list[list[np.ndarray]]:
        """SAM's best-IoU mask (bool HxW) for each box of each frame (one call for the batch)."""
        import torch

        _, _, sam, sproc = self._load()
        todo = [i for i, b in enumerate(boxes) if b]
        out: list[list[np.ndarray]] = [[] for _ in frames]
        if not todo:
            return out
        k = max(len(boxes[i]) for i in todo)
        # every image needs the same number of boxes: pad by repeating the best one (dropped below)
        bx = [[b.tolist() for b, _ in boxes[i]] + [boxes[i][0][0].tolist()] * (k - len(boxes[i])) for i in todo]
        inp = sproc(images=[frames[i] for i in todo], input_boxes=bx, return_tensors="pt")
        with torch.no_grad():
            emb = sam.get_image_embeddings(inp["pixel_values"].to(self.device))
            o = sam(image_embeddings=emb, input_boxes=inp["input_boxes"].to(self.device), multimask_output=True)
        ms = sproc.image_processor.post_process_masks(o.pred_masks.cpu(), inp["original_sizes"].cpu(),
                                                      inp["reshaped_input_sizes"].cpu())
        iou = o.iou_scores.cpu().numpy()
        for j, i in enumerate(todo):
            for q in range(len(boxes[i])):
                out[i].append(ms[j][q, int(np.argmax(iou[j, q]))].numpy().astype(bool))
        return out

    def detect_batch(self, frames: list[np.ndarray]) -> list[HandObservation]:
        boxes = self.boxes(frames)
        masks = self.masks(frames, boxes)
        out = []
        for f, bs, ms in zip(frames, boxes, masks):
            h, w = f.shape[:2]
            cands = []
            for (b, s), m in zip(bs, ms):
                x0, y0 = int(np.floor(b[0])), int(np.floor(b[1]))
                x1, y1 = int(np.ceil(b[2])), int(np.ceil(b[3]))
                inbox = np.zeros((h, w), bool)
                inbox[max(y0, 0):min(y1, h), max(x0, 0):min(x1, w)] = True
                m = m & inbox
                box_area = max(1, (min(x1, w) - max(x0, 0)) * (min(y1, h) - max(y0, 0)))
                if m.sum() < self.min_fill * box_area:
                    continue
                c = mask_centroid(m, 4)
                if c is not None:
                    cands.append(HandObservation(mask=m, centroid_px=c, score=s))
            if not cands:
                out.append(HandObservation())
                continue
            best = max(cands, key=lambda c: int(c.mask.sum()))
            out.append(HandObservation(mask=best.mask, centroid_px=best.centroid_px, score=best.score,
                                       candidates=cands))
        return out

    def detect(self, rgb: np.ndarray, index: int) -> HandObservation:
        """Read ahead `batch_size` frames from the clip (when this frame is the next one in order)
        and detect them in one batch; otherwise run this frame alone."""
        if index in self._ahead:
            return self._ahead.pop(index)
        if self.clip is not None and self.batch_size > 1:
            if self._it is None or self._next != index:
                self._it, self._next = self.clip.iter_frames(index), index
            batch, idx = [], []
            for i, f in self._it:
                batch.append(f if i != index else rgb)
                idx.append(i)
                self._next = i + 1
                if len(batch) >= self.batch_size:
                    break
            if idx and idx[0] == index:
                self._ahead = dict(zip(idx, self.detect_batch(batch)))
                return self._ahead.pop(index)
        return self.detect_batch([rgb])[0]

    def mask_for(self, clip, track, i, rgb=None):
        if rgb is None:
            rgb = clip.frame(i)
        return self.detect_batch([rgb])[0].mask

    def params(self) -> dict:
        return {"hands": self.name, "dino_dir": str(self.dino_dir), "sam_dir": str(self.sam_dir),
                "dino_fingerprint": dir_fingerprint(self.dino_dir), "sam_fingerprint": dir_fingerprint(self.sam_dir),
                "box_threshold": self.box_threshold, "text_threshold": self.text_threshold,
                "min_box_frac": self.min_box_frac, "max_box_frac": self.max_box_frac, "min_fill": self.min_fill,
                "max_candidates": self.max_candidates, "prompt": self.prompt}

    def close(self) -> None:
        self._ahead.clear()
        self._it = None
        self._models = None
