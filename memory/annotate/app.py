"""The annotation tool's web application (FastAPI): the page, its static files and a small JSON API on one dataset.

API (every error is a 4xx JSON ``{"detail": "<why>"}``; indices are checked against the dataset fixed at start):

=================================  ================================================================================
``GET /api/dataset``               task, number of demonstrations, frame kind, action names, which are annotated
``GET /api/demo/{i}``              one demonstration: actions, pairs, version, the expert matrix E, time spent
``GET /api/demo/{i}/frame/{t}``    frame ``o_t`` as PNG (``?size=thumb|large``)
``POST /api/demo/{i}/pairs``       add ``{"p": int, "q": int}``
``DELETE /api/demo/{i}/pairs/{p}/{q}``   remove that pair (the last one: the demonstration becomes unannotated)
``PUT /api/demo/{i}/pairs``        replace: ``{"pairs": [[p, q], ...] | null, "base": version}``; 409 if stale
``POST /api/demo/{i}/time``        add ``{"seconds": s}`` of annotation time
``POST /api/play``                 play mode: start an episode (``{"seed": int}`` optional)
``POST /api/play/{sid}/step``      take ``{"action": int}``
``POST /api/play/{sid}/save``      append the finished, successful episode to the dataset
=================================  ================================================================================

Requests that change anything must be JSON from the page's own origin (a cross-origin or non-JSON write is refused),
and the ``Host`` header must name this server, so another web site open in the same browser cannot edit the dataset.
"""

from __future__ import annotations

import base64
import contextlib
import functools
from pathlib import Path
from typing import Any, Literal

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, PlainTextResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, StrictFloat, StrictInt

from memory.annotate import frames
from memory.annotate.play import PlayMode, PlaySession
from memory.annotate.store import AnnotationStore, RequestError, pairs_version
from memory.data.format import DatasetError

STATIC = Path(__file__).with_name("static")
UNSAFE_METHODS = frozenset({"POST", "PUT", "DELETE", "PATCH"})


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PairBody(_Body):
    p: StrictInt
    q: StrictInt


class PutBody(_Body):
    pairs: list[tuple[StrictInt, StrictInt]] | None
    base: str


class TimeBody(_Body):
    seconds: StrictFloat | StrictInt


class StartBody(_Body):
    seed: StrictInt | None = None


class StepBody(_Body):
    action: StrictInt


def _validation_message(err: RequestValidationError) -> str:
    parts = []
    for e in err.errors():
        if e.get("type") == "json_invalid":  # its loc is a character offset: say where in words
            offset = next((x for x in e.get("loc", ()) if isinstance(x, int)), None)
            parts.append("body: not valid JSON" + (f" (at character {offset})" if offset is not None else ""))
            continue
        where = ".".join(str(x) for x in e.get("loc", ()) if x != "body") or "body"
        parts.append(f"{where}: {e.get('msg', 'invalid')}")
    return "; ".join(parts)


LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")


def host_name(header: str) -> str:
    """The host part of a ``Host`` header: ``"[::1]:8000"`` -> ``"::1"``, ``"localhost:80"`` -> ``"localhost"``."""
    header = header.strip().lower()
    if header.startswith("["):
        return header[1:].split("]", 1)[0]
    return header.split(":", 1)[0]


def create_app(store: AnnotationStore, *, frame_kind: str | None = None,
               allowed_hosts: list[str] | None = None) -> FastAPI:
    """The web application serving ``store``'s dataset.

    Args:
        store: the opened dataset.
        frame_kind: force ``"minigrid"`` or ``"rgb"`` frames (default: from the observation shape).
        allowed_hosts: ``Host`` header values accepted (default: the loopback names); ``["*"]`` accepts any.

    Returns:
        The FastAPI app; run it with uvicorn.
    """
    ds = store.ds
    kind = frames.frame_kind(ds.obs_shape, ds.manifest["obs_dtype"], override=frame_kind)
    names = frames.action_names(ds.task, ds.num_actions, ds.manifest)
    play = PlayMode(store)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        yield
        play.close()

    app = FastAPI(title="memory.annotate", docs_url=None, redoc_url=None, openapi_url=None, lifespan=lifespan)
    app.state.store, app.state.play = store, play
    hosts = {h.strip("[]").lower() for h in (allowed_hosts or LOOPBACK_NAMES)}

    @app.middleware("http")
    async def trusted_host(request: Request, call_next):
        # Starlette's TrustedHostMiddleware cuts "[::1]:8000" at the first colon; parse IPv6 brackets here.
        name = host_name(request.headers.get("host", ""))
        if "*" not in hosts and name not in hosts:
            return PlainTextResponse(f"Invalid host header {name!r}", status_code=400)
        return await call_next(request)

    @app.middleware("http")
    async def same_origin_json_writes(request: Request, call_next):
        # Browsers send Origin on cross-site writes; a form or no-cors fetch cannot set a JSON content type.
        if request.method in UNSAFE_METHODS:
            origin = request.headers.get("origin")
            host = request.headers.get("host", "")
            if origin is not None and origin.split("://", 1)[-1] != host:
                return JSONResponse({"detail": f"cross-origin request from {origin} refused"}, status_code=403)
            ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
            if request.method != "DELETE" and ctype != "application/json":
                return JSONResponse(
                    {"detail": f"send JSON (Content-Type: application/json), got {ctype or 'no content type'}"},
                    status_code=415,
                )
        return await call_next(request)

    @app.exception_handler(RequestError)
    async def _refused(request: Request, err: RequestError):
        return JSONResponse({"detail": str(err)}, status_code=err.status)

    @app.exception_handler(DatasetError)
    async def _damaged(request: Request, err: DatasetError):  # a dataset file damaged from outside: say which
        return JSONResponse({"detail": f"the dataset cannot be read: {err}"}, status_code=500)

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, err: RequestValidationError):
        return JSONResponse({"detail": f"malformed request: {_validation_message(err)}"}, status_code=422)

    @functools.lru_cache(maxsize=8192)
    def _png(checksum: str, i: int, t: int, size: str) -> bytes:
        return frames.png_bytes(frames.render_frame(store.observation(i, t), kind, size=size))  # type: ignore[arg-type]

    def demo_state(i: int) -> dict[str, Any]:
        i = store.check_demo(i)
        pairs = store.pairs(i)
        length = store.length(i)
        flags = store.annotated_flags()
        return {
            "index": i,
            "count": len(store),
            "length": length,
            "actions": store.actions(i),
            "pairs": pairs or [],
            "annotated": pairs is not None,
            "version": pairs_version(pairs),
            "expert": frames.expert_preview(pairs, length, recall=store.ds.recall),
            "annotation_seconds": store.annotation_seconds(i),
            "seed": int(store.ds.seeds[i]),
            "success": bool(store.ds.success[i]),
            "annotated_flags": flags,
            "annotated_count": sum(flags),
        }

    # ------------------------------------------------------------------------------------------------ pages

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})

    @app.get("/play", include_in_schema=False)
    def play_page() -> FileResponse:
        return FileResponse(STATIC / "play.html", headers={"Cache-Control": "no-cache"})

    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    # -------------------------------------------------------------------------------------------- annotation

    @app.get("/api/dataset")
    def dataset() -> dict[str, Any]:
        store.refresh()
        flags = store.annotated_flags()
        return {
            "name": store.root.name,
            "task": store.ds.task,
            "count": len(store),
            "obs_shape": list(store.ds.obs_shape),
            "frame_kind": kind,
            "action_names": names,
            "env_kwargs": store.ds.env_kwargs,
            "annotated_flags": flags,
            "annotated_count": sum(flags),
            "play": play.available(),
        }

    @app.get("/api/demo/{i}")
    def demo(i: int) -> dict[str, Any]:
        return demo_state(i)

    @app.get("/api/demo/{i}/frame/{t}")
    def frame(i: int, t: int, size: Literal["thumb", "large"] = "thumb") -> Response:
        i = store.check_demo(i)
        t = store.check_step(i, t)
        png = _png(store.ds.manifest.get("checksum", ""), i, t, size)
        return Response(png, media_type="image/png", headers={"Cache-Control": "private, max-age=3600"})

    @app.post("/api/demo/{i}/pairs")
    def add_pair(i: int, body: PairBody) -> dict[str, Any]:
        changed = store.add_pair(i, body.p, body.q)
        return {**demo_state(i), "changed": changed}

    @app.delete("/api/demo/{i}/pairs/{p}/{q}")
    def remove_pair(i: int, p: int, q: int) -> dict[str, Any]:
        store.remove_pair(i, p, q)
        return {**demo_state(i), "changed": True}

    @app.put("/api/demo/{i}/pairs")
    def put_pairs(i: int, body: PutBody) -> dict[str, Any]:
        store.put_pairs(i, None if body.pairs is None else [list(pq) for pq in body.pairs], base=body.base)
        return {**demo_state(i), "changed": True}

    @app.post("/api/demo/{i}/time")
    def add_time(i: int, body: TimeBody) -> dict[str, Any]:
        total = store.add_annotation_time(i, body.seconds)
        return {"index": store.check_demo(i), "annotation_seconds": total}

    # ------------------------------------------------------------------------------------------------- play

    def play_state(sid: str, session: PlaySession) -> dict[str, Any]:
        png = frames.png_bytes(frames.render_frame(session.observation, kind, size="large"))
        return {
            "session": sid,
            "seed": session.seed,
            "t": len(session.actions),
            "done": session.done,
            "success": session.success,
            "seconds": round(session.seconds, 3),
            "saved_as": session.saved_as,
            "frame": "data:image/png;base64," + base64.b64encode(png).decode(),
            "action_names": names,
        }

    @app.post("/api/play")
    def play_start(body: StartBody) -> dict[str, Any]:
        sid, session = play.start(body.seed)
        return play_state(sid, session)

    @app.post("/api/play/{sid}/step")
    def play_step(sid: str, body: StepBody) -> dict[str, Any]:
        return play_state(sid, play.step(sid, body.action))

    @app.post("/api/play/{sid}/save")
    def play_save(sid: str) -> dict[str, Any]:
        index = play.save(sid)
        return {**play_state(sid, play.get(sid)), "saved_as": index, "count": len(store)}

    return app
