"""`create_app(settings) -> FastAPI`: the job server, assembled; nothing runs at import.

The lifespan takes the runs directory (one server per directory), opens the store in it,
re-queues the episodes a previous server left running (they were cut short: completed ones
are never re-run), starts the worker pool and the event hub, and stops them in reverse
order. On a disk too full to open the store for writing it starts read-only instead (past
jobs, episodes, files and the page readable, new work refused with 507), and takes work
once space is back (`dexdash.api.core`).
"""

from __future__ import annotations

import asyncio
import fcntl
import functools
import importlib.resources
import sys
from collections.abc import AsyncIterator, Iterator
from contextlib import AsyncExitStack, asynccontextmanager, contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fastapi import Depends, FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

from dexdash.api.blinding import EpisodeAlias
from dexdash.api.body_limit import BodyLimit
from dexdash.api.core import IdlePool, ServerCore
from dexdash.api.deps import require_token
from dexdash.api.errors import AsciiJSONResponse, install_error_handlers
from dexdash.api.events import EventHub
from dexdash.api.resolver import Resolver
from dexdash.api.routes import api_router
from dexdash.api.settings import Settings
from dexdash.errors import DexdashError
from dexdash.io.disk import DiskFullError, is_disk_full
from dexdash.jobs.errors import StoreError
from dexdash.jobs.local_pool import LocalPool
from dexdash.jobs.ray_pool import RayPool, import_ray, parse_resources
from dexdash.jobs.store import Store
from dexdash.jobs.supervisor import WorkerPool

if TYPE_CHECKING:
    from dexdash.api.tracking import JobTrackers

__all__ = ["create_app"]

LOCK_FILENAME = ".dexdash-server.lock"
RECOVER_POLL_S = 2.0  # how often a read-only server looks for space again


def web_dir() -> Path:
    """Where the dashboard page is: the `web/` of the source tree this package is imported
    from, when it is (a checkout on PYTHONPATH serves its own page, not the installed
    one's), else the installed `dexdash.web`."""
    source = Path(__file__).resolve().parents[2] / "web"
    if (source / "__init__.py").is_file() and (source / "index.html").is_file():
        return source
    return Path(str(importlib.resources.files("dexdash.web")))


def _make_pool(settings: Settings, viewer_address: tuple[str, int] | None) -> WorkerPool:
    """The backend's pool: its own settings, then those both backends take alike."""
    backend = (
        functools.partial(
            RayPool,
            address=settings.ray_address,
            resources=parse_resources(settings.ray_resources),
        )
        if settings.backend == "ray"
        else functools.partial(LocalPool, device=settings.device)
    )
    return backend(
        settings.store_path,
        settings.runs_dir,
        settings.workers,
        grace_s=settings.shutdown_grace_s,
        viewer_address=viewer_address,
        min_free_mb=settings.min_free_mb,
    )


def _open_writable(settings: Settings) -> Store:
    """The store, open for writing, with what a previous server left running re-queued."""
    store = Store(settings.store_path)
    try:
        store.requeue_running()
    except BaseException:
        store.close()
        raise
    return store


def _open_store(settings: Settings) -> tuple[Store, str | None]:
    """The store for writing, or, on a disk too full for that, read-only with the reason."""
    try:
        return _open_writable(settings), None
    except (StoreError, DiskFullError, OSError) as exc:
        state = settings.disk.state()
        if not (is_disk_full(exc) or not state.ok):
            raise
        reason = state.reason() or f"the store cannot be written: {exc}"
    print(f"dexdash: starting read-only: {reason}", file=sys.stderr)
    return Store(settings.store_path, read_only=True), f"the server is read-only: {reason}"


async def _take_work_when_space(
    core: ServerCore, settings: Settings, stack: AsyncExitStack, viewer_address: Any
) -> None:
    """A read-only server's wait for space: then the store is opened for writing, the pool
    and a new event hub started and swapped in (the old hub's clients reconnect)."""
    while True:
        await asyncio.sleep(RECOVER_POLL_S)
        if not settings.disk.state().ok:
            continue
        try:
            store = await asyncio.to_thread(_open_writable, settings)
        except (StoreError, DiskFullError, OSError) as exc:
            if not (is_disk_full(exc) or not settings.disk.state().ok):
                print(f"dexdash: still read-only: {exc}", file=sys.stderr)
            continue
        stack.callback(store.close)
        pool = _make_pool(settings, viewer_address)
        await asyncio.to_thread(pool.start)
        stack.push_async_callback(asyncio.to_thread, pool.close)
        # A private server's stream reaches token holders only: it is not cut for strangers.
        redacted = settings.token is not None and not settings.private
        events = EventHub(store, poll_s=settings.events_poll_s, redacted=redacted)
        await events.start()  # stopped at the end as `core.events`
        old_events = core.events
        core.store, core.pool, core.events, core.read_only = store, pool, events, None
        if core.trackers is not None:
            core.trackers.use_store(store)
        await old_events.stop()
        print("dexdash: there is space again: the server takes work", file=sys.stderr)
        return


@contextmanager
def _runs_dir_lock(runs_dir: Path) -> Iterator[None]:
    """Hold `runs_dir` for this server: a second one would re-queue our running episodes.
    The kernel drops the lock when the process dies, SIGKILL included."""
    runs_dir.mkdir(parents=True, exist_ok=True)
    with open(runs_dir / LOCK_FILENAME, "a") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DexdashError(
                f"another dexdash server is using {runs_dir}; stop it, or give this one "
                "another --runs_dir"
            ) from None
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _start_trackers(settings: Settings, store: Store) -> JobTrackers:
    """The trackers every job is logged to once it ends (`dexdash serve --log_to`)."""
    from dexdash.api.tracking import JobTrackers
    from dexdash.trackers.tracker import TrackerSettings

    tracker_settings = TrackerSettings(mlflow_experiment=settings.mlflow_experiment)
    trackers = JobTrackers(store, settings.log_to, tracker_settings, runs_dir=settings.runs_dir)
    return trackers.start()


@asynccontextmanager
async def _lifespan(app: FastAPI) -> AsyncIterator[dict[str, Any]]:
    settings: Settings = app.state.settings
    async with AsyncExitStack() as stack:
        stack.enter_context(_runs_dir_lock(settings.runs_dir))
        store, read_only = _open_store(settings)
        stack.callback(store.close)
        viewer = None
        if settings.viewer:
            from dexdash.viz import Viewer

            viewer = Viewer(
                host=settings.viewer_host,
                port=settings.viser_port,
                runs_dir=settings.runs_dir,
                alias=EpisodeAlias(store),  # a blind duel's episodes by pair and policy
            )
            await asyncio.to_thread(viewer.start)
            stack.callback(viewer.stop)  # after the pool: workers publish until they stop
        viewer_address = None if viewer is None else viewer.channel_address
        trackers = _start_trackers(settings, store) if settings.log_to else None
        if trackers is not None:  # closed after the pool: a job that ends as it closes is kept
            stack.callback(trackers.close)
        pool: WorkerPool = IdlePool()
        if read_only is None:
            pool = _make_pool(settings, viewer_address)
            await asyncio.to_thread(pool.start)
            stack.push_async_callback(asyncio.to_thread, pool.close)
        events = EventHub(store, poll_s=settings.events_poll_s, redacted=settings.token is not None)
        await events.start(follow=read_only is None)
        stack.push_async_callback(lambda: core.events.stop())  # the hub in use at the end
        resolver = Resolver(threads=settings.resolve_threads, timeout_s=settings.resolve_timeout_s)
        stack.callback(resolver.close)
        core = ServerCore(store, pool, events, resolver, viewer, settings.disk, read_only, trackers)
        if read_only is not None:
            task = asyncio.create_task(_take_work_when_space(core, settings, stack, viewer_address))
            stack.callback(task.cancel)
        if store.count_jobs() == 0:  # the dashboard's URL follows once the port is bound
            print("dexdash: no jobs yet: press 'Run the demo' in the dashboard", file=sys.stderr)
        if viewer is not None:
            print(f"dexdash: live 3D viewer at {viewer.url}", file=sys.stderr)
        yield {"core": core}


def create_app(settings: Settings | None = None) -> FastAPI:
    """The FastAPI app of the job server (`Settings()` from the environment by default)."""
    settings = Settings() if settings is None else settings
    if settings.private and settings.token is None:
        raise DexdashError(
            "--private (DEXDASH_PRIVATE) makes every read need the token, and this server "
            "has none: set DEXDASH_TOKEN"
        )
    if settings.token is None and settings.listens_beyond_loopback and not settings.insecure:
        raise DexdashError(
            f"--host {settings.host} makes the server reachable from other machines, and "
            "without a token anyone there can submit and cancel jobs: set DEXDASH_TOKEN, "
            "or pass --insecure (DEXDASH_INSECURE=1) if this network is yours alone"
        )
    if settings.backend == "ray":
        import_ray()  # refused now rather than in the lifespan, when Ray is missing
        parse_resources(settings.ray_resources)  # a bad --ray_resources, likewise
        if settings.device is not None:
            raise DexdashError(
                f"--device {settings.device} applies to the local backend's workers; Ray "
                "places its workers itself (drop --device, or use --backend local)"
            )
    else:
        for flag, value in (
            ("--ray_address", settings.ray_address),
            ("--ray_resources", settings.ray_resources),
        ):
            if value is not None:
                raise DexdashError(
                    f"{flag} {value!r} needs --backend ray; this server's backend is "
                    f"{settings.backend}"
                )
    app = FastAPI(
        title="dexdash",
        default_response_class=AsciiJSONResponse,
        summary="Evaluation server for learned bimanual dexterous manipulation policies",
        lifespan=_lifespan,
        dependencies=[Depends(require_token)],
    )
    app.state.settings = settings
    app.add_middleware(BodyLimit, max_bytes=settings.max_request_bytes)
    install_error_handlers(app)
    app.include_router(api_router)

    @app.get("/operator", include_in_schema=False)
    @app.get("/operator/{job_id}", include_in_schema=False)
    def operator_page(job_id: str | None = None) -> FileResponse:
        """The operator's view of a real-robot job (a phone or tablet by the robot)."""
        return FileResponse(web_dir() / "operator.html", media_type="text/html")

    @app.get("/duel", include_in_schema=False)
    @app.get("/duel/{duel_id}", include_in_schema=False)
    def duel_page(duel_id: str | None = None) -> FileResponse:
        """The operator's view of a blind duel at a robot (names only policy 1 and 2)."""
        return FileResponse(web_dir() / "duel.html", media_type="text/html")

    # The dashboard: static files shipped in the package, served after the API routes.
    app.mount("/", StaticFiles(directory=web_dir(), html=True), name="web")
    return app
