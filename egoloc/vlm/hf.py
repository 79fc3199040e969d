"""`hf:PATH`: a local Hugging Face image-text-to-text model (Qwen2-VL / Qwen2.5-VL, SmolVLM /
Idefics3, LLaVA, ...), never downloaded: every load uses local_files_only=True.

The model's own chat template builds the prompt; decoding is greedy; CUDA is used when present,
else the CPU. Without torchvision (not needed by EgoLoc) the slow PIL image processors are used,
and processors that insist on a video processor (Qwen2-VL's) are loaded image-only. torch and
transformers are imported only when this backend is built, so the core runs without them.
"""
from __future__ import annotations

import hashlib
import inspect
import io
import json
import threading
from pathlib import Path

from ..errors import InputError
from ..hfmodels import dtype_kw, first_line, torch_device
from .base import Backend, VLMReply, VLMRequest, reply_tokens

WEIGHT_PATTERNS = ("*.safetensors", "pytorch_model*.bin", "model*.safetensors.index.json", "pytorch_model.bin.index.json")
PROCESSOR_FILES = ("preprocessor_config.json", "processor_config.json")
TOKENIZER_FILES = ("tokenizer.json", "tokenizer_config.json", "tokenizer.model", "vocab.json")


def check_model_dir(path: str | Path) -> Path:
    """The resolved directory, or an InputError naming it and what it lacks."""
    p = Path(path).expanduser()
    if not p.exists():
        raise InputError(f"{p}: no such model directory (hf: loads local directories only, never downloads)")
    if not p.is_dir():
        raise InputError(f"{p}: not a directory (hf:PATH wants a saved transformers model directory)")
    missing = []
    cfg = p / "config.json"
    if not cfg.is_file():
        missing.append("config.json")
    else:
        try:
            c = json.loads(cfg.read_text(encoding="utf-8"))
            if not isinstance(c, dict) or "model_type" not in c:
                raise ValueError
        except (OSError, ValueError):
            raise InputError(f"{cfg}: unreadable or not a transformers config (no model_type)") from None
    if not any(any(p.glob(pat)) for pat in WEIGHT_PATTERNS):
        missing.append("model weights (*.safetensors or pytorch_model*.bin)")
    if not any((p / f).is_file() for f in PROCESSOR_FILES):
        missing.append("image processor config (preprocessor_config.json)")
    if not any((p / f).is_file() for f in TOKENIZER_FILES):
        missing.append("tokenizer files")
    if missing:
        raise InputError(f"{p}: incomplete model directory, missing {', '.join(missing)}")
    return p.resolve()


def image_only(processor_cls):
    """The processor class without its video processor (which needs torchvision); images only."""
    attrs = [a for a in getattr(processor_cls, "attributes", []) if a != "video_processor"]
    if attrs == list(getattr(processor_cls, "attributes", [])):
        return processor_cls
    return type(processor_cls.__name__, (processor_cls,), {"attributes": attrs, "__module__": processor_cls.__module__})


def load_processor(path: Path):
    import transformers
    from transformers import AutoConfig, AutoProcessor
    from transformers.models.auto.processing_auto import PROCESSOR_MAPPING_NAMES, processor_class_from_name

    kw = dict(local_files_only=True, use_fast=False)
    if transformers.utils.is_torchvision_available():
        return AutoProcessor.from_pretrained(path, **kw)
    name = None
    for f in PROCESSOR_FILES + ("tokenizer_config.json",):
        try:
            name = json.loads((path / f).read_text(encoding="utf-8")).get("processor_class") or name
        except (OSError, ValueError, AttributeError):
            pass
        if name:
            break
    if not name:
        model_type = AutoConfig.from_pretrained(path, local_files_only=True).model_type
        name = PROCESSOR_MAPPING_NAMES.get(model_type)
    cls = processor_class_from_name(name) if name else None
    if cls is None:
        return AutoProcessor.from_pretrained(path, **kw)
    return image_only(cls).from_pretrained(path, **kw)


class HFBackend(Backend):
    name = "hf"

    def __init__(self, path: str | Path, *, max_new_tokens: int = 16, device: str | None = None):
        self.path = check_model_dir(path)
        self.model = self.path.name
        self.max_new_tokens = int(max_new_tokens)
        self._device = device
        self._lock = threading.Lock()
        self._loaded = None
        self._scope = self._fingerprint()

    def _fingerprint(self) -> str:
        """Changes when the weights or config change (part of the cache key)."""
        h = hashlib.sha256((self.path / "config.json").read_bytes())
        for pat in WEIGHT_PATTERNS:
            for f in sorted(self.path.glob(pat)):
                st = f.stat()
                h.update(f"{f.name}:{st.st_size}:{int(st.st_mtime)}".encode())
        return f"{self.path}:{h.hexdigest()[:16]}"

    def params(self) -> dict:
        return {"do_sample": False, "max_new_tokens": self.max_new_tokens}

    def cache_scope(self) -> str:
        return self._scope

    def load(self):
        """(processor, model, device); loaded once, on first use. A directory that does not load is
        an InputError naming it."""
        if self._loaded is not None:
            return self._loaded
        try:
            import torch
            import transformers
        except ImportError as e:
            raise InputError(f"--vlm hf: needs torch and transformers (pip install 'egoloc[hf]'): {e}") from None
        try:
            processor = load_processor(self.path)
            device = torch_device(self._device)
            dtype = torch.bfloat16 if device.startswith("cuda") and torch.cuda.is_bf16_supported() else torch.float32
            model = None
            errors = []
            dtype_arg = {dtype_kw(): dtype}
            for auto in ("AutoModelForImageTextToText", "AutoModelForVision2Seq"):
                cls = getattr(transformers, auto, None)
                if cls is None:
                    continue
                try:
                    model = cls.from_pretrained(self.path, local_files_only=True, **dtype_arg)
                    break
                except ValueError as e:          # not registered for this auto class
                    errors.append(e)
            if model is None:
                raise errors[-1] if errors else ValueError("no image-text-to-text model class")
            model.to(device).eval()
        except InputError:
            raise
        except Exception as e:
            raise InputError(f"{self.path}: cannot load the model ({first_line(e)})") from None
        template = getattr(processor, "chat_template", None) or getattr(getattr(processor, "tokenizer", None), "chat_template", None)
        if not template:
            raise InputError(f"{self.path}: the model has no chat template (chat_template.json / .jinja)")
        processor.chat_template = template
        self._loaded = (processor, model, device)
        return self._loaded

    def complete(self, req: VLMRequest) -> VLMReply:
        import torch
        from PIL import Image

        processor, model, device = self.load()
        image = Image.open(io.BytesIO(req.image_png)).convert("RGB")
        messages = [{"role": "user", "content": [{"type": "image"}, {"type": "text", "text": req.prompt}]}]
        with self._lock, torch.inference_mode():
            text = processor.apply_chat_template(messages, add_generation_prompt=True, tokenize=False)
            inputs = processor(text=[text], images=[image], return_tensors="pt")
            if "token_type_ids" in inputs and "token_type_ids" not in inspect.signature(model.forward).parameters:
                inputs.pop("token_type_ids")
            inputs = inputs.to(device)
            tok = getattr(processor, "tokenizer", processor)
            pad = tok.pad_token_id if tok.pad_token_id is not None else tok.eos_token_id
            out = model.generate(**inputs, do_sample=False, max_new_tokens=reply_tokens(req, self.max_new_tokens),
                                 pad_token_id=pad)
            n_in = int(inputs["input_ids"].shape[1])
            new = out[:, n_in:]
            reply = processor.batch_decode(new, skip_special_tokens=True)[0]
        return VLMReply(text=reply.strip(), prompt_tokens=n_in, completion_tokens=int(new.shape[1]))
