"""The FastAPI application of ``ninb serve``: routes, limits, API key, jobs."""

from __future__ import annotations

import asyncio
import threading
import time
from contextlib import asynccontextmanager
from typing import Any, Dict, Tuple

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.formparsers import MultiPartException
from starlette.requests import ClientDisconnect

from ..errors import BvhError, KeyframeError, NinbError
from ..keyframes import Keyframes
from ..json_text import JsonTextError, load_json
from ..keyframes_json import keyframes_to_dict
from ..rig.adapter import check_rig
from ..rig.commands import own_skeleton_doc
from .config import ServeConfig
from .engine import Engine, RequestError, Work
from .limits import Limits, error_response as _error
from .schemas import ErrorBody, InbetweenAnswer, InbetweenRequest, JobStatus, Options, keyframes_doc_schema

__all__ = ["create_app"]

def _loc(loc) -> str:
    parts = [str(p) for p in loc if p not in ("body",)]
    return ".".join(parts) if parts else "body"


def _invalid(e: ValidationError) -> "RequestError":
    """A 422 naming the first invalid field, in the words of the check that refused it."""
    first = e.errors()[0]
    field = _loc(first["loc"])
    msg = str(first["msg"]).removeprefix("Value error, ").removeprefix(f"{field}: ")
    return RequestError(422, field, msg)


def _form_value(text: str):
    """A form field's value as the JSON body would give it: ``4`` a number, ``true`` a bool,
    ``null`` None, anything else the string itself (then checked as strictly as JSON is)."""
    try:
        v = load_json(text)
    except JsonTextError:
        return text
    return v if v is None or isinstance(v, (bool, int, float)) else text



def _runnable_methods(pipe) -> list:
    """The methods this server's model can run: the motion-space baselines only where its folder
    holds their checkpoints (the evaluation's rule, :func:`ninb.eval.settings.default_methods`)."""
    from ..eval.settings import default_methods

    return [m for m in default_methods(pipe) if m != "real"]

class Service:
    """The state behind the routes: the engine, the job table, request parsing, answers."""

    def __init__(self, engine: Engine, config: ServeConfig) -> None:
        self.engine, self.config = engine, config
        self.jobs: Dict[str, Tuple[Work, Dict[str, Any]]] = {}

    # --- request -> Work -------------------------------------------------------------
    async def parse(self, request: Request) -> Tuple[Work, Dict[str, Any]]:
        ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
        try:
            if ctype == "application/json":
                return self._from_json(await request.body())
            if ctype == "multipart/form-data":
                return await self._from_form(request)
        except ClientDisconnect:
            raise RequestError(499, "request", "client disconnected before its body arrived") from None
        except MultiPartException as e:
            raise RequestError(422, "body", f"not a valid multipart form ({e.message})") from None
        raise RequestError(415, "content-type", f"expected application/json or multipart/form-data, got {ctype or 'none'!r}")

    def _from_json(self, body: bytes) -> Tuple[Work, Dict[str, Any]]:
        try:
            doc = load_json(body)
        except JsonTextError as e:
            raise RequestError(422, "body", str(e).removeprefix("$: ")) from None
        try:
            req = InbetweenRequest.model_validate(doc)
        except ValidationError as e:
            raise _invalid(e) from None
        own = own_skeleton_doc(req.keyframes, self.engine.pipe.skeleton)  # keys on the client's own rig
        try:
            keys = Keyframes.from_json(req.keyframes, skeleton=None if own else self.engine.pipe.skeleton,
                                       path="$.keyframes")
        except KeyframeError as e:
            where, _, msg = str(e).partition(": ")
            raise RequestError(422, where, msg or where) from None
        if own:
            self._check_rig(keys, "keyframes.skeleton")
        units = req.keyframes.get("units") or {}
        out = {"format": req.format or "json", "rotation": units.get("rotation", "quaternion"),
               "length_unit": units.get("length", "m")}
        return self._work(keys, req), out

    async def _from_form(self, request: Request) -> Tuple[Work, Dict[str, Any]]:
        form = await request.form(max_files=1, max_fields=16, max_part_size=self.config.max_body_bytes)
        try:
            return await self._parse_form(form)
        finally:
            await form.close()  # the upload's spooled temporary file

    async def _parse_form(self, form) -> Tuple[Work, Dict[str, Any]]:
        from ..io.bvh import DEFAULT_SCALE, load_bvh_bytes

        upload = form.get("bvh")
        if upload is None or isinstance(upload, str):
            raise RequestError(422, "bvh", "expected a BVH file part named `bvh`")
        fields = {k: _form_value(v) for k, v in form.items() if k not in ("bvh", "frames", "scale") and isinstance(v, str)}
        files = [k for k, v in form.items() if not isinstance(v, str) and k != "bvh"]
        if files:
            raise RequestError(422, files[0], "unexpected file part (only `bvh`)")
        frames_text = form.get("frames")
        if not isinstance(frames_text, str) or not frames_text.strip():
            raise RequestError(422, "frames", "expected comma-separated keyframe indices, e.g. 0,40,80")
        try:
            frames = [int(x) for x in frames_text.split(",") if x.strip()]
        except ValueError:
            raise RequestError(422, "frames", f"expected comma-separated integers, got {frames_text[:80]!r}") from None
        if len(frames) > self.config.max_frames:
            raise RequestError(422, "frames", f"{len(frames)} keyframes; at most max_frames={self.config.max_frames}")
        scale = DEFAULT_SCALE  # as ninb.load_bvh and the CLI; the units check names the scale to use
        if isinstance(form.get("scale"), str):
            try:
                scale = float(form["scale"])
            except ValueError:
                raise RequestError(422, "scale", "expected a number (file units to metres)") from None
            if not (scale > 0 and scale < 1e6):
                raise RequestError(422, "scale", f"expected a positive number below 1e6, got {form['scale']!r}")
        try:
            opts = Options.model_validate(fields)
        except ValidationError as e:
            raise _invalid(e) from None
        data = await upload.read()
        try:
            motion = load_bvh_bytes(data, "upload.bvh", scale=scale)  # parsed in memory; no path is opened
            keys = Keyframes.from_motion(motion, frames)
        except BvhError as e:
            raise RequestError(422, "bvh", str(e)) from None
        except KeyframeError as e:
            raise RequestError(422, "frames", str(e).removeprefix("frames: ")) from None
        except NinbError as e:
            raise RequestError(422, "bvh", str(e)) from None
        self._check_rig(keys, "bvh")
        return self._work(keys, opts), {"format": opts.format or "bvh", "rotation": "quaternion", "length_unit": "m"}

    def _check_rig(self, keys: Keyframes, field: str) -> None:
        """A rig the pipeline would refuse (not a humanoid, no person's height) is a 422."""
        try:
            check_rig(keys, self.engine.pipe.skeleton)
        except KeyframeError as e:
            raise RequestError(422, field, str(e)) from None

    def _work(self, keys: Keyframes, o: Options) -> Work:
        cfg, pipe = self.config, self.engine.pipe
        if o.n_samples > cfg.max_samples:
            raise RequestError(422, "n_samples", f"{o.n_samples}; at most max_samples={cfg.max_samples}")
        steps = o.steps if o.steps is not None else cfg.default_steps
        if steps is None:
            steps = pipe.default_steps  # the model's default sampler (model.json "sampler")
        top = min(cfg.max_steps, pipe.schedule.num_steps)
        if steps > top:
            raise RequestError(422, "steps", f"{steps}; at most {top} (max_steps and the model's schedule)")
        length = o.length if o.length is not None else int(keys.frames.max()) + 1
        if length > cfg.max_frames:
            raise RequestError(422, "length", f"{length} frames; at most max_frames={cfg.max_frames}")
        if int(keys.frames.max()) >= length:
            raise RequestError(422, "length", f"{length} frames do not reach the last key at frame {int(keys.frames.max())}")
        if keys.is_partial and o.method == "slerp":
            raise RequestError(422, "method", "slerp interpolates full-body poses and cannot honour partial keys; "
                                              "use a diffusion method (img, none, dps, ...)")
        if o.method not in _runnable_methods(pipe):
            raise RequestError(422, "method", f"{o.method}: this server's model has no {o.method} checkpoint")
        scale = o.cfg if o.cfg is not None else pipe.default_cfg(o.method)
        return Work(keys, length, o.n_samples, o.method, steps, scale, o.seed, o.exact, o.cleanup)

    # --- answers ---------------------------------------------------------------------
    def answer(self, work: Work, motions, out: Dict[str, Any]) -> Dict[str, Any]:
        res: Dict[str, Any] = {"method": work.method, "steps": work.steps, "cfg": float(work.cfg), "seed": work.seed,
                               "batched_with": work.batched_with}
        if out["format"] == "bvh":
            from ..io.bvh import motion_to_raw
            from ..io.raw import format_raw

            res["bvh"] = [format_raw(motion_to_raw(m)) for m in motions]
        else:
            res["motions"] = [keyframes_to_dict(Keyframes.from_motion(m, range(m.n_frames)), out["rotation"], out["length_unit"])
                              for m in motions]
        return res

    @staticmethod
    def failure(e: BaseException) -> RequestError:
        if isinstance(e, RequestError):
            return e
        if isinstance(e, NinbError):
            where, _, msg = str(e).partition(": ")
            if msg and len(where) < 80 and " " not in where.strip():
                return RequestError(422, where, msg)
            return RequestError(422, "keyframes", str(e))
        return RequestError(422, "request", f"sampling failed: {type(e).__name__}: {e}")

    # --- jobs ------------------------------------------------------------------------
    def expire_jobs(self) -> None:
        now = time.monotonic()
        for jid in [j for j, (w, _) in self.jobs.items() if w.finished and now - w.finished > self.config.job_ttl_s]:
            del self.jobs[jid]

    def job_status(self, work: Work, out: Dict[str, Any]) -> Dict[str, Any]:
        st: Dict[str, Any] = {"id": work.id, "status": work.state, "progress": round(work.progress(), 4)}
        if work.state == "done":
            st["result"] = self.answer(work, work.future.result(), out)
        elif work.state == "failed":
            exc = work.future.exception()
            f = self.failure(exc) if exc is not None else RequestError(422, "request", "failed")
            st["error"] = {"status": f.status, "field": f.field, "detail": str(f)}
        return st


def _openapi(app: FastAPI):
    """OpenAPI with the real request bodies (the routes parse JSON or multipart themselves)."""
    if app.openapi_schema:
        return app.openapi_schema
    s = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
    body = InbetweenRequest.model_json_schema(ref_template="#/components/schemas/{model}")
    comps = s.setdefault("components", {}).setdefault("schemas", {})
    comps.update(body.pop("$defs", {}))
    comps["InbetweenRequest"] = body
    comps["Keyframes"] = keyframes_doc_schema()
    form = {"type": "object", "required": ["bvh", "frames"], "properties": {
        "bvh": {"type": "string", "format": "binary"}, "frames": {"type": "string", "example": "0,40,80"},
        "scale": {"type": "number"}, **{k: v for k, v in Options.model_json_schema()["properties"].items()}}}
    rb = {"required": True, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/InbetweenRequest"}},
                                        "multipart/form-data": {"schema": form}}}
    for path in ("/v1/inbetween", "/v1/jobs"):
        s["paths"][path]["post"]["requestBody"] = rb
    app.openapi_schema = s
    return s


def create_app(config: ServeConfig, pipe: Any = None, warm: bool = True) -> FastAPI:
    """The application; ``pipe`` (an InBetweener) is loaded from ``config.model`` when None."""
    state: Dict[str, Any] = {}

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        p = pipe
        if p is None:
            from ..pipeline import InBetweener

            p = await asyncio.to_thread(InBetweener.from_pretrained, config.model)
        engine = Engine(p, config)
        engine.start(warm=warm)
        state["service"] = Service(engine, config)
        app.state.engine = engine
        try:
            yield
        finally:
            svc = state.pop("service")
            for w, _ in svc.jobs.values():  # nobody can fetch a job's answer after exit
                if w.state == "queued":
                    w.cancel()
            # in-flight requests had shutdown_timeout_s (uvicorn's graceful wait); queued ones get a
            # second, then sampling stops at its next step
            await asyncio.to_thread(engine.stop, 1.0)

    app = FastAPI(title="ninb serve", version="1", lifespan=lifespan,
                  description="Generative motion in-betweening over HTTP. Keyframes use the ninb-keyframes v1 schema.")
    app.state.stopping = threading.Event()  # set on SIGTERM by ninb.serve.server.run_server
    app.add_middleware(Limits, config=config, stopping=app.state.stopping)

    def svc() -> Service:
        s = state.get("service")
        if s is None:
            raise RequestError(503, "server", "starting or stopping")
        return s

    @app.exception_handler(RequestError)
    async def _req_error(request: Request, e: RequestError):
        headers = {"Retry-After": "1"} if e.status in (429, 503) else None
        return _error(e.status, e.field, str(e), headers)

    @app.exception_handler(RequestValidationError)
    async def _val_error(request: Request, e: RequestValidationError):
        first = e.errors()[0] if e.errors() else {"loc": (), "msg": "invalid request"}
        return _error(422, _loc(first["loc"]), f"{_loc(first['loc'])}: {first['msg']}")

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, e: StarletteHTTPException):
        detail = str(e.detail)
        return _error(e.status_code, detail.split(":", 1)[0] if ":" in detail else "request", detail)

    @app.get("/", include_in_schema=False)
    async def page():
        """The web page: upload a BVH, key it, in-between, view, download (ninb.view)."""
        from fastapi.responses import HTMLResponse

        from ..view import service_page

        return HTMLResponse(service_page())

    @app.get("/health", responses={503: {"model": ErrorBody}})
    async def health():
        """200 once the model is loaded and has sampled once; 503 before."""
        s = state.get("service")
        if s is None or not s.engine.ready.is_set():
            return JSONResponse({"status": "loading"}, status_code=503, headers={"Retry-After": "1"})
        if s.engine.warm_error:
            return JSONResponse({"status": "error", "detail": s.engine.warm_error}, status_code=503)
        return {"status": "ready"}

    @app.get("/v1/model")
    async def model():
        """Skeleton, fps, window, methods, limits and the options this build supports."""
        s = svc()
        p, sk = s.engine.pipe, s.engine.pipe.skeleton
        return {"name": p.card.get("name", str(config.model)), "fps": float(p.fps), "window": int(p.window),
                "skeleton": {"joints": list(sk.names), "parents": [int(x) for x in sk.parents],
                             "offsets": sk.offsets.tolist(), "channels": [list(c) for c in sk.channels]},
                "file_scale": float(p.vae.file_scale),
                "methods": _runnable_methods(p),
                "default_cfg": {m: p.default_cfg(m) for m in _runnable_methods(p)},
                "max_model_steps": int(p.schedule.num_steps),
                "limits": {**config.limits(), "default_steps": config.default_steps or p.default_steps},
                "supports": {"exact": True, "cleanup": True, "per_request_seeds_in_batches": True,
                             "bit_exact": bool(config.bit_exact), "joint_masks": False},
                "keyframes_schema": "ninb-keyframes v1 (GET /v1/schema/keyframes)",
                "stats": dict(s.engine.stats), "queued": s.engine.queued()}

    @app.get("/v1/schema/keyframes")
    async def keyframes_schema():
        """The JSON Schema of keyframe documents (ninb-keyframes v1)."""
        from ..keyframes_json import schema

        return schema()

    @app.post("/v1/inbetween", response_model=InbetweenAnswer,
              responses={413: {"model": ErrorBody}, 415: {"model": ErrorBody}, 422: {"model": ErrorBody}, 429: {"model": ErrorBody}})
    async def inbetween(request: Request):
        """Sample in-betweens now (JSON keyframes, or a multipart BVH upload with `frames`)."""
        s = svc()
        work, out = await s.parse(request)
        s.engine.submit(work)
        fut = asyncio.wrap_future(work.future)
        deadline = time.monotonic() + config.request_timeout_s
        while True:
            done, _ = await asyncio.wait({fut}, timeout=0.05)
            if done:
                break
            if await request.is_disconnected():
                work.cancel()
                return _error(499, "request", "client disconnected")
            if time.monotonic() > deadline:
                work.cancel()
                raise RequestError(429, "request_timeout_s", f"not answered within {config.request_timeout_s:g} s "
                                   "(server busy or request too long: use POST /v1/jobs)")
        if fut.cancelled():
            return _error(499, "request", "cancelled")
        exc = fut.exception()
        if exc is not None:
            raise s.failure(exc)
        return JSONResponse(await asyncio.to_thread(s.answer, work, fut.result(), out))

    @app.post("/v1/jobs", status_code=202, response_model=JobStatus, response_model_exclude_none=True,
              responses={413: {"model": ErrorBody}, 422: {"model": ErrorBody}, 429: {"model": ErrorBody}})
    async def create_job(request: Request):
        """Queue a request (same body as /v1/inbetween); poll GET /v1/jobs/{id}."""
        s = svc()
        s.expire_jobs()
        if len(s.jobs) >= config.max_jobs:
            raise RequestError(429, "jobs", f"{len(s.jobs)} jobs kept (max_jobs={config.max_jobs}); delete finished ones or retry later")
        work, out = await s.parse(request)
        s.engine.submit(work)
        s.jobs[work.id] = (work, out)
        return JSONResponse(s.job_status(work, out), status_code=202)

    @app.get("/v1/jobs/{job_id}", response_model=JobStatus, response_model_exclude_none=True, responses={404: {"model": ErrorBody}})
    async def get_job(job_id: str):
        """Status and progress; the answer once done."""
        s = svc()
        s.expire_jobs()
        if job_id not in s.jobs:
            raise RequestError(404, "job_id", "no such job (unknown, or expired)")
        work, out = s.jobs[job_id]
        return await asyncio.to_thread(s.job_status, work, out)

    @app.delete("/v1/jobs/{job_id}", response_model=JobStatus, response_model_exclude_none=True, responses={404: {"model": ErrorBody}})
    async def delete_job(job_id: str):
        """Cancel a queued or running job (its rows leave the batch) and forget it."""
        s = svc()
        if job_id not in s.jobs:
            raise RequestError(404, "job_id", "no such job (unknown, or expired)")
        work, _ = s.jobs.pop(job_id)
        work.cancel()
        return {"id": work.id, "status": work.state, "progress": round(work.progress(), 4)}

    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]
    return app
