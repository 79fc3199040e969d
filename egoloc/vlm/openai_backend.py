"""`openai:MODEL` and `azure:DEPLOYMENT`: the official openai client, for the OpenAI API and any
OpenAI-compatible server (vLLM, Ollama, llama.cpp, LM Studio) through a base URL.

The client is built with max_retries=0 so that EgoLoc's retry policy is the only one; failures
are classified here (TransientError: timeout, connection, 429, 408/409, 5xx, garbled body;
PermanentError: other 4xx). The key is read from the environment (or a .env the user named)
only. Every reply and error text is scrubbed of it (and of URL credentials) by the client
(`Backend.redact`). Requests stay on the configured origin: a redirect elsewhere is a failed call.
Each request has a deadline for the whole exchange (EGOLOC_VLM_DEADLINE, by default twice the
timeout, which bounds each read) and a cap on the bytes received (EGOLOC_VLM_MAX_BYTES); a breach
is a TransientError. The key must be printable ASCII, all an HTTP header can carry.
"""
from __future__ import annotations

import base64
import email.utils
import time

from ..errors import InputError
from .accounting import price_for
from .base import Backend, VLMReply, VLMRequest, reply_tokens
from .endpoint import (PROBE_TIMEOUT_S, ReplyRefused, bounded, check_base_url, limit_transports,
                       refuse_cross_origin_redirects, refuse_encoded_replies, safe_url, url_credentials)
from .errors import PermanentError, TransientError
from .retry import ENV_SETTINGS, env_setting

DETAILS = ("high", "low", "auto", "none")
_REASONING_PREFIXES = ("o1", "o3", "o4", "gpt-5")   # reject temperature/top_p/max_tokens
LOCAL_KEY = "not-needed"                            # placeholder for keyless local servers


def _retry_after(headers) -> float | None:
    if headers is None:
        return None
    try:
        ms = headers.get("retry-after-ms")
        if ms is not None:
            return float(ms) / 1000.0
        v = headers.get("retry-after")
        if v is None:
            return None
        try:
            return float(v)
        except ValueError:
            when = email.utils.parsedate_to_datetime(v)
            return max(0.0, when.timestamp() - time.time())
    except (TypeError, ValueError, OverflowError):
        return None


class OpenAIBackend(Backend):
    name = "openai"

    def __init__(self, model: str = "gpt-4o", *, base_url: str | None = None, timeout: float | None = None,
                 temperature: float | None = None, top_p: float | None = None, detail: str | None = None,
                 max_tokens: int | None = 64, env: dict[str, str] | None = None):
        import os

        env = dict(os.environ) if env is None else env
        self.model = model
        self.base_url = base_url or env.get("OPENAI_BASE_URL") or None
        if self.base_url:
            check_base_url(self.base_url, "--base-url" if base_url else "OPENAI_BASE_URL")
        if timeout is None:     # per-request seconds for whole runs
            timeout = env_setting("EGOLOC_VLM_TIMEOUT", env)
        self.timeout = float(timeout)
        self.temperature = 0.0 if temperature is None else float(temperature)
        self.top_p = None if top_p is None else float(top_p)
        self.detail = (detail or "high").lower()
        if self.detail not in DETAILS:
            raise InputError(f"--detail {detail!r}: use one of {', '.join(DETAILS)}")
        most = ENV_SETTINGS["EGOLOC_VLM_TIMEOUT"][3]     # the variable's bound: an endless wait has no deadline
        if not 0 < self.timeout <= most:
            raise InputError(f"--timeout {timeout!r}: must be more than 0 and at most {most:g} seconds")
        self.deadline = env_setting("EGOLOC_VLM_DEADLINE", env) or 2.0 * self.timeout
        self.max_bytes = int(env_setting("EGOLOC_VLM_MAX_BYTES", env))
        self.max_tokens = max_tokens
        self.reasoning = model.lower().startswith(_REASONING_PREFIXES) and not self.base_url
        self.price_per_mtok = price_for(model)
        self._secrets: list[str] = []
        self._client = self._make_client(env)

    # -- construction (Azure overrides) ---------------------------------------------------------
    def _make_client(self, env: dict[str, str]):
        import openai

        key = env.get("OPENAI_API_KEY") or ""
        if not key:
            if not self.base_url:
                raise InputError("--vlm openai: OPENAI_API_KEY is not set (export it, "
                                 "or give --base-url of a local OpenAI-compatible server)")
            key = LOCAL_KEY
        check_key(key, "OPENAI_API_KEY")
        self._remember(key)
        return openai.OpenAI(api_key=key, base_url=self.base_url, timeout=self.timeout, max_retries=0,
                             http_client=self._http_client())

    def _http_client(self):
        """The openai client's defaults, plus the hooks that refuse redirects to another origin and
        compressed replies, and connections that keep each request's deadline and size cap."""
        import openai

        client = openai.DefaultHttpxClient(
            timeout=self.timeout, headers={"Accept-Encoding": "identity"},
            event_hooks={"request": [], "response": [refuse_cross_origin_redirects, refuse_encoded_replies]})
        if not limit_transports(client):
            raise RuntimeError("this httpx has no connection pool to bound (EGOLOC_VLM_DEADLINE cannot be kept)")
        return client

    def _remember(self, secret: str) -> None:
        if secret and secret != LOCAL_KEY:
            self._secrets.append(secret)
        self._secrets.extend(url_credentials(self.base_url))

    def secrets(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(self._secrets))

    # -- Backend --------------------------------------------------------------------------------
    def params(self) -> dict:
        p: dict = {"detail": self.detail}
        if not self.reasoning:
            p.update(temperature=self.temperature, top_p=self.top_p, max_tokens=self.max_tokens)
        return p

    def cache_scope(self) -> str:
        return safe_url(self.base_url) or ""

    def endpoint(self) -> str:
        """Where requests go (provenance), without credentials."""
        return safe_url(self.base_url) or "https://api.openai.com/v1"

    def check_endpoint(self, timeout_s: float = PROBE_TIMEOUT_S) -> None:
        """One cheap request (GET models, no retries, `timeout_s` for the whole exchange): any HTTP
        answer, an error status, a redirect or a reply past the size cap included, means the server
        is there; no answer is an InputError."""
        import openai

        budget = None
        try:
            with bounded(timeout_s, self.max_bytes) as budget:     # a drip is no answer; a flood is one
                self._client.with_options(timeout=timeout_s, max_retries=0).models.list()
        except openai.APITimeoutError:
            raise InputError(f"VLM endpoint {self.endpoint()} did not answer within {timeout_s:g} s") from None
        except openai.APIConnectionError as e:
            if not _too_many_redirects(e) and not (budget is not None and budget.breach == "size"):
                raise InputError(f"cannot reach the VLM endpoint {self.endpoint()} ({_cause(e, self.redact)})") \
                    from None
        except Exception:   # an HTTP answer of any kind (404, 401, a redirect, an odd body): reachable
            pass

    def request_body(self, req: VLMRequest) -> dict:
        image: dict = {"url": "data:image/png;base64," + base64.b64encode(req.image_png).decode("ascii")}
        if self.detail != "none":
            image["detail"] = self.detail
        body: dict = {
            "model": self.model,
            "messages": [{"role": "user", "content": [{"type": "text", "text": req.prompt},
                                                      {"type": "image_url", "image_url": image}]}],
        }
        if not self.reasoning:
            body["temperature"] = self.temperature
            if self.top_p is not None:
                body["top_p"] = self.top_p
            if self.max_tokens:
                body["max_tokens"] = reply_tokens(req, self.max_tokens)
        return body

    def _failure(self, e: Exception) -> Exception:
        """The TransientError / PermanentError for an openai client error."""
        import openai

        if isinstance(e, openai.APITimeoutError):
            return TransientError(f"timeout after {self.timeout:g} s")
        if isinstance(e, openai.APIConnectionError):
            if _too_many_redirects(e):
                return PermanentError(f"too many redirects within {self.endpoint()}")
            return TransientError(f"connection error: {_cause(e, self.redact)} (endpoint {self.endpoint()})",
                                  connection=True)
        if isinstance(e, openai.APIStatusError):
            status = e.status_code
            msg = self.redact(" ".join(str(getattr(e, "message", e)).split())[:300])
            if status == 429 or status in (408, 409) or status >= 500:
                return TransientError(f"HTTP {status}: {msg}", retry_after=_retry_after(e.response.headers))
            return PermanentError(f"HTTP {status}: {msg}")
        if isinstance(e, openai.APIResponseValidationError):     # a 200 with a garbled body
            return TransientError(self.redact(f"unreadable response body: {type(e).__name__}"))
        return PermanentError(self.redact(" ".join(f"{type(e).__name__}: {e}".split())[:300]))

    def complete(self, req: VLMRequest) -> VLMReply:
        import openai

        budget = None
        try:
            with bounded(self.deadline, self.max_bytes) as budget:
                resp = self._client.chat.completions.create(**self.request_body(req))
        except ReplyRefused as e:
            raise PermanentError(str(e)) from e
        except Exception as e:
            if budget is not None and budget.breach:    # whatever the client made of the cut-off exchange
                raise TransientError(budget.message()) from e
            if isinstance(e, openai.APIError):
                raise self._failure(e) from e
            if isinstance(e, ValueError):               # 200 with a garbled body
                raise TransientError(self.redact(f"unreadable response body: {type(e).__name__}")) from e
            raise
        try:
            choice = resp.choices[0]
            msg = choice.message
            text = msg.content if msg.content is not None else (getattr(msg, "refusal", None) or "")
        except (AttributeError, IndexError, TypeError) as e:
            raise TransientError("response without choices") from e
        usage = getattr(resp, "usage", None)
        return VLMReply(text=str(text),
                        prompt_tokens=getattr(usage, "prompt_tokens", None) if usage else None,
                        completion_tokens=getattr(usage, "completion_tokens", None) if usage else None,
                        extra={"finish_reason": getattr(choice, "finish_reason", None)})


def check_key(key: str, name: str) -> str:
    """`key` if an HTTP header can carry it (printable ASCII, no spaces at its ends), else an
    InputError naming the variable (never the key)."""
    bad = next((i for i, c in enumerate(key) if not " " <= c <= "~"), None)
    if bad is not None:
        c = key[bad]
        what = "a line break" if c in "\r\n" else ("a control character" if ord(c) < 32 or ord(c) == 127
                                                    else "a non-ASCII character")
        raise InputError(f"{name} holds {what} at position {bad + 1}: an HTTP header cannot carry it "
                         f"(check how the key was copied)")
    if key != key.strip():
        raise InputError(f"{name} begins or ends with a space (check how the key was copied)")
    return key


def _cause(e: BaseException, redact) -> str:
    """The low-level reason of a connection error ("[Errno 111] Connection refused"), scrubbed."""
    cause = e.__cause__ or e.__context__
    text = str(cause or e) or type(cause or e).__name__
    return redact(" ".join(text.split())[:200])


def _too_many_redirects(e: BaseException) -> bool:
    cause = e.__cause__ or e.__context__
    return type(cause).__name__ == "TooManyRedirects"


class AzureBackend(OpenAIBackend):
    """Azure OpenAI: the model is a deployment name; AZURE_OPENAI_ENDPOINT, AZURE_OPENAI_API_KEY
    and OPENAI_API_VERSION (default 2024-06-01) come from the environment."""

    name = "azure"
    DEFAULT_API_VERSION = "2024-06-01"

    def __init__(self, deployment: str, **kw):
        kw.pop("base_url", None)
        super().__init__(deployment, **kw)

    def _make_client(self, env: dict[str, str]):
        import openai

        endpoint = env.get("AZURE_OPENAI_ENDPOINT")
        key = env.get("AZURE_OPENAI_API_KEY")
        missing = [n for n, v in (("AZURE_OPENAI_ENDPOINT", endpoint), ("AZURE_OPENAI_API_KEY", key)) if not v]
        if missing:
            raise InputError(f"--vlm azure: {' and '.join(missing)} not set")
        check_base_url(endpoint or "", "AZURE_OPENAI_ENDPOINT")
        self.base_url = endpoint
        check_key(key or "", "AZURE_OPENAI_API_KEY")
        self._remember(key or "")
        self.api_version = env.get("OPENAI_API_VERSION") or self.DEFAULT_API_VERSION
        return openai.AzureOpenAI(azure_endpoint=endpoint, api_key=key, api_version=self.api_version,
                                  timeout=self.timeout, max_retries=0, http_client=self._http_client())

    def cache_scope(self) -> str:
        return f"{safe_url(self.base_url)}|{self.api_version}"
