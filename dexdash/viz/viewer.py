"""`Viewer`: the live 3D viewer, a viser server showing running and finished episodes.

Workers publish body poses to `viewer.channel_address` (an `EpisodeFeed`); a receiver
thread keeps the newest frame of each episode; a draw thread, at most `fps` times a second,
moves each browser's bodies to the newest frame of the episode that browser shows, or to
the current state of its replay. A frame a browser had no time for is never drawn: only the
newest counts. With no browser connected nothing is drawn at all.

Workers also send what the policy sees (camera images, the point cloud: a few times a
second, `dexdash.viz.observations`); the newest of each episode's keys is kept for the API
(`observations`, `observation`), and a browser showing an episode sees its point cloud in
the scene (live: the newest, until the episode ends; replay: the recorded one at the
replayed step, when the episode was recorded with its observations).

Each browser chooses for itself (`ClientView`). One that has not chosen follows the
viewer's default: the newest running episode, or the episode the API asked for with
`show(job_id, episode_index)` until `follow_live()`. That default is shared by every
following browser (the dashboard's choice); a browser's own choice is its own.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import viser

from dexdash.errors import DexdashError
from dexdash.viz.channel import DEFAULT_MAX_HZ, EpisodeKey, PoseFrame, PoseReceiver
from dexdash.viz.drawing import draw_live, draw_replay
from dexdash.viz.live import STALE_AFTER_S, LiveEpisode, LiveEpisodes, LiveObservations
from dexdash.viz.models import ModelCache
from dexdash.viz.observations import ObsFrame
from dexdash.viz.recordings import EPISODES_DIR, RecordingRef, Recordings
from dexdash.viz.view import ClientView, EpisodeAlias, Target

__all__ = [
    "DEFAULT_VISER_PORT",
    "EpisodeNotFoundError",
    "LiveEpisodeInfo",
    "Viewer",
    "ViewerStatus",
]

DEFAULT_VISER_PORT = 8080
RESCAN_EVERY_S = 2.0  # how often the runs directory is searched for finished episodes
MAX_LISTED_RECORDINGS = 50  # finished episodes offered in the dropdown (newest first)
_RECV_TIMEOUT_S = 0.2


class EpisodeNotFoundError(DexdashError, LookupError):
    """An episode the viewer was asked to show that is neither running nor recorded."""


@dataclass(frozen=True)
class LiveEpisodeInfo:
    """A running episode, as its newest frame describes it."""

    job_id: str
    episode_index: int
    worker: str
    task: str
    step: int
    return_: float
    success: bool


@dataclass(frozen=True)
class ViewerStatus:
    """What `GET /api/viewer` reports."""

    url: str
    channel_address: tuple[str, int]
    clients: int
    running: tuple[LiveEpisodeInfo, ...]
    default: Target | None  # None: following the newest running episode
    frames_received: int
    frames_malformed: int


class Viewer:
    """A viser server on `host:port` showing the episodes workers publish to
    `channel_address`, and the finished ones under `runs_dir` (or `add_recording`).

    `port` is where viser starts looking: a port in use moves it to the next free one, so
    read `url`. `channel_host` is the address workers send to: loopback by default, a
    routable one (or "0.0.0.0") when workers run on other machines. `alias` names an
    episode (job id, index) in the overlay and the episode list when it has a name for it
    (a blind duel's episodes are its pair's policy 1 or 2).
    """

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int = DEFAULT_VISER_PORT,
        channel_host: str = "127.0.0.1",
        channel_port: int = 0,
        runs_dir: str | Path | None = None,
        fps: float = DEFAULT_MAX_HZ,
        stale_after_s: float = STALE_AFTER_S,
        label: str = "dexdash",
        alias: EpisodeAlias | None = None,
    ) -> None:
        if not (fps > 0):
            raise ValueError(f"fps must be > 0; got {fps}")
        self.host = host
        self._port = int(port)
        self._channel_host = channel_host
        self._channel_port = int(channel_port)
        self.fps = float(fps)
        self.label = label
        self.alias = alias
        self.models = ModelCache()
        self.recordings = Recordings(self.models, runs_dir)
        self.live = LiveEpisodes(stale_after_s=stale_after_s)
        self.observed = LiveObservations()
        self._server: viser.ViserServer | None = None
        self._receiver: PoseReceiver | None = None
        self._views: dict[int, ClientView] = {}
        self._views_lock = threading.Lock()
        self._default: Target | None = None
        self._stop = threading.Event()
        self._stopped = False
        self._threads: list[threading.Thread] = []
        self._rescanned_at_s = -float("inf")
        # What `alias` last called the listed episodes, and a count of its changes.
        self._names: tuple[int, tuple[str | None, ...]] = (0, ())
        self.frames_drawn = 0
        self._reported: set[str] = set()

    # -- lifecycle

    def start(self) -> Viewer:
        """Bind the channel, start viser and the receive and draw threads."""
        if self._server is not None or self._stopped:
            raise RuntimeError("a viewer starts once; make a new Viewer to start again")
        from dexdash.contract import CONTROL_DT_S

        self._states_per_s = 1.0 / CONTROL_DT_S
        self._receiver = PoseReceiver(self._channel_host, self._channel_port)
        try:
            # viser prints a banner; stdout is for results (`dexdash eval` prints its JSON).
            with contextlib.redirect_stdout(sys.stderr):
                self._server = viser.ViserServer(
                    host=self.host, port=self._port, label=self.label, verbose=False
                )
        except BaseException:
            self._receiver.close()
            self._receiver = None
            raise
        # A compact panel that folds away: the scene is often shown small, in the dashboard.
        gui = self._server.gui
        if hasattr(gui, "main_panel"):  # newer viser docks its panels, each one folds away
            gui.configure_theme(control_width="small", show_share_button=False)
            gui.main_panel.dock_right()
        else:
            gui.configure_theme(
                control_layout="collapsible", control_width="small", show_share_button=False
            )
        self._server.on_client_connect(self._on_connect)
        self._server.on_client_disconnect(self._on_disconnect)
        self._stop.clear()
        for name, target in (("receive", self._receive_loop), ("draw", self._draw_loop)):
            thread = threading.Thread(target=target, name=f"dexdash-viewer-{name}", daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def stop(self) -> None:
        """Stop the threads, the viser server and the channel; safe to call twice."""
        self._stopped = True
        self._stop.set()
        for thread in self._threads:
            thread.join()
        self._threads.clear()
        if self._server is not None:
            with contextlib.redirect_stdout(sys.stderr):
                self._server.stop()
            self._server = None
        if self._receiver is not None:
            self._receiver.close()
            self._receiver = None
        self.recordings.close()
        self.models.close()

    def __enter__(self) -> Viewer:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    @property
    def port(self) -> int:
        return self._require_server().get_port()

    @property
    def url(self) -> str:
        """The page to open in a browser."""
        host = "localhost" if self.host in ("0.0.0.0", "::", "") else self.host
        return f"http://{host}:{self.port}"

    @property
    def channel_address(self) -> tuple[str, int]:
        """Where workers send frames: `EpisodeFeed(viewer.channel_address, worker=...)`."""
        if self._receiver is None:
            raise RuntimeError("viewer not started; call start() first")
        return self._receiver.address

    def _require_server(self) -> viser.ViserServer:
        if self._server is None:
            raise RuntimeError("viewer not started; call start() first")
        return self._server

    # -- what the API asks

    def show(self, job_id: str, episode_index: int) -> Target:
        """Make `job_id`'s episode `episode_index` what following browsers show: live while
        it runs, else its recording. Raises EpisodeNotFoundError when it is neither."""
        key = EpisodeKey(str(job_id), int(episode_index))
        now = time.monotonic()
        running = {e.key for e in self.live.running(now)}
        if key in running:
            target = Target("live", key)
        elif self.recordings.find(key) is not None:
            target = Target("replay", key)
        elif self.live.get(key) is not None:  # ended, its file not written yet
            target = Target("live", key)
        else:
            listed = ", ".join(str(k) for k in sorted(running)) or "none"
            where = (
                f"no {self.recordings.runs_dir}/{key.job_id}/{EPISODES_DIR}/"
                f"episode_{key.episode_index:04d}.hdf5"
                if self.recordings.runs_dir is not None
                else "no recording added"
            )
            raise EpisodeNotFoundError(
                f"episode {key} is not running and not recorded ({where}); running: {listed}"
            )
        self._default = target
        return target

    def follow_live(self) -> None:
        """Following browsers show the newest running episode again."""
        self._default = None

    def add_recording(
        self, job_id: str, episode_index: int, path: str | Path, *, demo: str | None = None
    ) -> None:
        """Offer a finished episode stored outside the runs directory (e.g. `dexdash eval`'s
        dataset file, `demo` naming its group) for replay."""
        path = Path(path)
        mtime_s = path.stat().st_mtime
        self.recordings.add(
            RecordingRef(EpisodeKey(str(job_id), int(episode_index)), path, demo, mtime_s)
        )

    def observations(self, job_id: str, episode_index: int) -> dict[str, ObsFrame]:
        """The newest camera image and point cloud of each key an episode sent (empty: it
        sent none, or it is no longer among the last episodes that did)."""
        return self.observed.of(EpisodeKey(str(job_id), int(episode_index)))

    def observation(self, job_id: str, episode_index: int, key: str) -> ObsFrame | None:
        """The newest frame of one observation key of an episode, if any came."""
        return self.observed.get(EpisodeKey(str(job_id), int(episode_index)), key)

    def status(self) -> ViewerStatus:
        now = time.monotonic()
        running = tuple(_info(e) for e in self.live.running(now))
        receiver = self._receiver
        with self._views_lock:
            clients = len(self._views)
        return ViewerStatus(
            url=self.url,
            channel_address=self.channel_address,
            clients=clients,
            running=running,
            default=self._default,
            frames_received=0 if receiver is None else receiver.received,
            frames_malformed=0 if receiver is None else receiver.malformed,
        )

    # -- clients

    def _on_connect(self, client: viser.ClientHandle) -> None:
        view = ClientView(client)
        with self._views_lock:
            self._views[client.client_id] = view

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._views_lock:
            self._views.pop(client.client_id, None)

    # -- threads

    def _receive_loop(self) -> None:
        receiver = self._receiver
        assert receiver is not None
        malformed = 0
        while not self._stop.is_set():
            try:
                frame = receiver.recv(_RECV_TIMEOUT_S)
                if isinstance(frame, PoseFrame):
                    self.live.add(frame, time.monotonic())
                elif frame is not None:
                    self.observed.add(frame)
                elif receiver.malformed > malformed:
                    malformed = receiver.malformed
                    self._report(
                        "malformed", f"dexdash viewer: dropped a datagram: {receiver.last_error}"
                    )
            except Exception:
                self._report(
                    "receive", "dexdash viewer: receiving failed:\n" + traceback.format_exc()
                )

    def _draw_loop(self) -> None:
        # Ticks at twice the frame rate, each browser drawn at most `fps` times a second: a
        # frame published at `fps` is then drawn within half a frame, instead of the two
        # clocks beating and skipping some.
        period_s = 0.5 / self.fps
        next_s = time.monotonic()
        while not self._stop.is_set():
            try:
                self._draw_all(time.monotonic())
            except Exception:
                self._report("draw", "dexdash viewer: drawing failed:\n" + traceback.format_exc())
            next_s = max(next_s + period_s, time.monotonic())
            self._stop.wait(max(0.0, next_s - time.monotonic()))

    def _report(self, kind: str, text: str) -> None:
        """Print a background failure (once per kind: a broken frame source repeats)."""
        if kind not in self._reported:
            self._reported.add(kind)
            print(text, file=sys.stderr)

    def _draw_all(self, now_s: float) -> None:
        with self._views_lock:
            views = list(self._views.values())
        if not views:
            return
        running = self.live.running(now_s)
        if now_s - self._rescanned_at_s >= RESCAN_EVERY_S:
            self._rescanned_at_s = now_s
            self.recordings.rescan()
            self._rename(running)
        version = (self.live.version, self.recordings.version, self._names[0])
        connected = self._require_server().get_clients()
        options: list[tuple[Target, str]] | None = None
        for view in views:
            if view.client.client_id not in connected:
                continue  # it left; its disconnect callback drops it
            try:
                if view.options_version != version:
                    if options is None:
                        options = [
                            (
                                Target("live", e.key),
                                f"{Target('live', e.key).titled(self.alias)} · {e.worker}",
                            )
                            for e in sorted(running, key=lambda e: e.key)
                        ]
                        refs = self.recordings.refs()[:MAX_LISTED_RECORDINGS]
                        options += [
                            (Target("replay", r.key), Target("replay", r.key).titled(self.alias))
                            for r in refs
                        ]
                    view.set_options(options, version)
                self._draw_view(view, now_s, running)
            except Exception:
                # One browser's failure (it left mid-update, a bad file) must not stop the others.
                text = traceback.format_exc()
                self._report("view", f"dexdash viewer: drawing for a browser failed:\n{text}")
                view.drawn = None
                view.set_overlay(f"**Viewer error**\n\n```\n{text[-1500:]}\n```")

    def _rename(self, running: list[LiveEpisode]) -> None:
        """Count a change of what `alias` calls the listed episodes (a blind duel ended: its
        episodes are named by their jobs again), so that every list is made anew."""
        if self.alias is None:
            return
        refs = self.recordings.refs()[:MAX_LISTED_RECORDINGS]
        keys = [e.key for e in running] + [r.key for r in refs]
        names = tuple(self.alias(k.job_id, k.episode_index) for k in keys)
        if names != self._names[1]:
            self._names = (self._names[0] + 1, names)

    def _draw_view(self, view: ClientView, now_s: float, running: list[LiveEpisode]) -> None:
        if now_s - view.drawn_at_s < 0.75 / self.fps:
            return
        with view.lock:
            chosen = view.selection
        target = chosen or self._default
        if target is None:  # follow the newest running episode, else keep the last shown
            target = Target("live", running[0].key) if running else view.shown
        if target is None:
            return
        if target != view.shown:
            view.shown = target
            view.drawn = None
            view.hide_cloud()
            if target.kind == "live":
                view.stop_replay()
        if target.kind == "live":
            drawn = draw_live(
                view,
                target,
                now_s,
                live=self.live,
                observed=self.observed,
                models=self.models,
                alias=self.alias,
            )
        else:
            drawn = draw_replay(
                view,
                target,
                now_s,
                recordings=self.recordings,
                states_per_s=self._states_per_s,
                alias=self.alias,
            )
        self.frames_drawn += drawn


def _info(episode: LiveEpisode) -> LiveEpisodeInfo:
    frame = episode.latest
    env_args: dict[str, Any] = frame.meta.env_args
    return LiveEpisodeInfo(
        job_id=frame.meta.job_id,
        episode_index=frame.meta.episode_index,
        worker=frame.meta.worker,
        task=str(env_args.get("env_name", "")),
        step=frame.step,
        return_=frame.return_,
        success=frame.success,
    )
