"""``hoid-fsim station``: the monitoring station as a web service (aiohttp).

- ``GET /``: the page (static assets from the package: no CDN, no internet at run time);
- ``GET /ws``: a WebSocket; on connect the server sends a ``snapshot`` (the last minute of
  every station), then a ``frame`` ``fps`` times a second with what is new;
- ``GET /api/state``: the current values as JSON (for scripts and health checks).

Read-only: nothing a browser sends reaches the bus. Bound to 127.0.0.1 unless told otherwise;
bound anywhere else it requires a token (``?token=...`` once, then a cookie, or an
``Authorization: Bearer`` header).

Sources: the bus (a zenoh client session; zenoh reconnects by itself when the hub restarts) or
a recorder file played back at 1x-10x (``--replay``).
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import json
import secrets
import sys
import threading
import time
from pathlib import Path
from typing import Any

from .state import TOPIC_SCHEMA, Views

STATIC = Path(__file__).parent / "static"
TOPICS = tuple(TOPIC_SCHEMA)  # what the station subscribes to / replays


def is_loopback(host: str) -> bool:
    if host in ("localhost",):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


# ---------------------------------------------------------------------- sources
class BusSource:
    """Every station's loop, estimate, alert and event keys and node tokens -> ``views``."""

    def __init__(self, views: Views, session, stations: str = "*"):
        import zenoh

        from ..bus import keys

        self.views, self._zenoh, self._keys = views, zenoh, keys
        self._subs = [
            session.declare_subscriber(f"{keys.ROOT}/{stations}/{t}", self._on_sample) for t in TOPICS
        ]
        self._subs.append(
            session.liveliness().declare_subscriber(
                f"{keys.ROOT}/{stations}/node/*", self._on_token, history=True
            )
        )
        self._session, self._stations = session, stations
        self._stop = threading.Event()
        self._poller = threading.Thread(target=self._poll_status, daemon=True)
        self._poller.start()

    def _poll_status(self, every: float = 2.0) -> None:
        """The monitor's status queryable of every station, every ``every`` seconds."""
        while not self._stop.wait(every):
            try:
                replies = list(
                    self._session.get(f"{self._keys.ROOT}/{self._stations}/monitor/status", timeout=1.0)
                )
            except Exception:  # the session is closing, or the hub is away: try again later
                continue
            for r in replies:
                if r.ok is None:
                    continue
                try:
                    station, _ = self._keys.split(str(r.ok.key_expr))
                except ValueError:
                    continue
                self.views.on_status(station, r.ok.payload.to_bytes())

    def _on_sample(self, sample) -> None:
        try:
            station, topic = self._keys.split(str(sample.key_expr))
        except ValueError:
            return self.views.reject("key")
        self.views.on_message(station, topic, sample.payload.to_bytes(), time.monotonic())

    def _on_token(self, sample) -> None:
        try:
            station, rest = self._keys.split(str(sample.key_expr))
        except ValueError:
            return
        self.views.on_token(station, rest.rsplit("/", 1)[-1], sample.kind == self._zenoh.SampleKind.PUT)

    def close(self) -> None:
        from ..nodes.base import undeclare

        self._stop.set()
        undeclare(*self._subs)


class ReplaySource:
    """A recorder file (``bus.jsonl``) played into ``views`` at ``speed`` x the run's clock,
    streamed: an hour's file is read as it is played, in memory that does not grow with its
    length (entries are put in receive order through a small reorder buffer)."""

    REORDER = 4096  # entries held to put a locally unordered file in receive order

    def __init__(self, views: Views, path: str | Path, speed: float = 1.0, loop: bool = False):
        from ..recording import LogStream

        if not 0.1 <= speed <= 100:
            raise ValueError(f"replay speed must be in 0.1 .. 100, got {speed}")
        self.views, self.speed, self.loop = views, float(speed), loop
        p = Path(path)
        if p.is_dir():
            p = p / "bus.jsonl"
        self.log = LogStream(p)
        if self.log.header is None:
            raise ValueError(f"{p}: empty recording")
        self.path = p
        self.station = self.log.header.get("station")
        self.played = 0
        self.error: str | None = None  # why the replay stopped early, if it did
        self.done = threading.Event()
        self.stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    @property
    def skipped(self) -> int:
        """Unreadable lines met so far in this pass over the file."""
        return self.log.bad

    def timed(self):
        """``(entry, clock)`` in receive order: the run's own clock [s] at which to play each
        entry, each loop sample at its t, anything else at the t of the last loop sample before
        it (a lockstep run was recorded faster than real time); a new run in the same file
        continues the clock 1 s on."""
        import heapq

        heap: list = []
        clock, t_prev = 0.0, None

        def clocked(e: dict):
            nonlocal clock, t_prev
            m = e.get("msg")
            t = m.get("t") if isinstance(m, dict) else None
            key = str(e.get("key", ""))
            if key.endswith("/loops") and isinstance(t, list) and t:  # several samples: the last one's t
                t = t[-1]
            if key.endswith(("/loop", "/loops")) and isinstance(t, (int, float)) and not isinstance(t, bool):
                if t_prev is not None and t < t_prev:  # a new run in the same file
                    clock += 1.0
                clock += max(0.0, t - (t_prev if t_prev is not None and t >= t_prev else t))
                t_prev = t
            return e, clock

        for n, e in enumerate(self.log):
            rx = e.get("rx")
            if not isinstance(rx, (int, float)) or isinstance(rx, bool):
                continue
            heapq.heappush(heap, (rx, n, e))
            if len(heap) > self.REORDER:
                yield clocked(heapq.heappop(heap)[2])
        while heap:
            yield clocked(heapq.heappop(heap)[2])

    def _run(self) -> None:
        try:
            self._play()
        except Exception as exc:  # the file went away or broke mid-replay: say so, end the replay
            self.error = f"{type(exc).__name__}: {exc}"
            print(f"[station] replay of {self.path} stopped: {self.error}", file=sys.stderr, flush=True)
        finally:
            self.done.set()

    def _play(self) -> None:
        from ..bus import keys

        while not self.stop.is_set():
            t0 = time.monotonic()
            for e, te in self.timed():
                wait = t0 + te / self.speed - time.monotonic()
                if wait > 0 and self.stop.wait(wait):
                    return
                try:
                    station, topic = keys.split(e["key"])
                except (ValueError, KeyError):
                    continue
                if "live" in e:
                    self.views.on_token(station, topic.rsplit("/", 1)[-1], e["live"] == "put")
                elif "msg" in e and topic in TOPICS:
                    self.views.on_message(station, topic, e["msg"], time.monotonic())
                self.played += 1
            self.done.set()
            if not self.loop:
                return

    def close(self) -> None:
        self.stop.set()


# ---------------------------------------------------------------------- the web service
class StationService:
    def __init__(
        self,
        views: Views,
        host: str = "127.0.0.1",
        port: int = 8765,
        token: str | None = None,
        fps: float = 25.0,
        info: dict | None = None,
    ):
        self.views, self.host, self.port, self.fps = views, host, int(port), float(fps)
        self.token = token
        self.info = info or {}
        self.clients: set = set()
        self.sent_frames = 0
        self._runner: Any = None

    # -- auth
    def _authorised(self, request) -> bool:
        if self.token is None:
            return True
        got = request.query.get("token") or request.cookies.get("hoid_token") or ""
        h = request.headers.get("Authorization", "")
        if h.startswith("Bearer "):
            got = got or h[7:]
        return hmac.compare_digest(got.encode(), self.token.encode())

    def app(self):
        from aiohttp import web

        @web.middleware
        async def auth(request, handler):
            if not self._authorised(request):
                return web.Response(status=401, text="401: this station needs its token (?token=...)\n")
            resp = await handler(request)
            if self.token is not None and request.query.get("token"):
                resp.set_cookie("hoid_token", self.token, httponly=True, samesite="Strict")
            return resp

        async def index(request):
            return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})

        async def state(request):
            return web.json_response(
                {"info": self.info, **self.views.summary(time.monotonic()), "clients": len(self.clients)}
            )

        app = web.Application(middlewares=[auth])
        app.router.add_get("/", index)
        app.router.add_get("/ws", self._ws)
        app.router.add_get("/api/state", state)
        app.router.add_static("/static/", STATIC, show_index=False)
        return app

    async def _ws(self, request):
        from aiohttp import WSMsgType, web

        ws = web.WebSocketResponse(heartbeat=5.0, max_msg_size=1 << 16)
        await ws.prepare(request)
        await ws.send_str(
            json.dumps(
                {"type": "snapshot", "info": self.info, **self.views.snapshot(time.monotonic())},
                allow_nan=False,
                default=str,
            )
        )
        self.clients.add(ws)
        try:
            async for msg in ws:  # read-only: what a browser sends is ignored
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            self.clients.discard(ws)
        return ws

    async def _broadcast(self) -> None:
        period = 1.0 / self.fps
        while True:
            await asyncio.sleep(period)
            if not self.clients:
                self.views.frame(time.monotonic())  # drop what nobody will see
                continue
            data = json.dumps(
                {"type": "frame", **self.views.frame(time.monotonic())}, allow_nan=False, default=str
            )
            for ws in list(self.clients):
                try:
                    await asyncio.wait_for(ws.send_str(data), timeout=1.0)
                except Exception:  # a slow or gone browser: drop it, it reconnects
                    self.clients.discard(ws)
                    await ws.close()
            self.sent_frames += 1

    async def serve(self, stop: threading.Event) -> None:
        from aiohttp import web

        self._runner = web.AppRunner(self.app(), access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        task = asyncio.create_task(self._broadcast())
        try:
            while not stop.is_set():
                await asyncio.sleep(0.2)
        finally:
            task.cancel()
            for ws in list(self.clients):
                await ws.close()
            await self._runner.cleanup()


def url(host: str, port: int, token: str | None) -> str:
    h = f"[{host}]" if ":" in host else host
    return f"http://{h}:{port}/" + (f"?token={token}" if token else "")


def run_station(a) -> int:
    """The ``station`` subcommand."""
    from ..bus.session import open_session
    from ..nodes.base import stop_on_signals
    from ..nodes.commands import _log

    host, _, port = a.listen.rpartition(":")
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port)
    except ValueError:
        raise ValueError(f"--listen must be HOST:PORT, got {a.listen!r}") from None
    token = a.token
    if not is_loopback(host) and not token:
        token = secrets.token_urlsafe(18)
        _log("station", f"bound to {host}, not loopback: a token is required; generated one")
    views = Views(history_s=a.history, decimate=a.decimate)
    stop = threading.Event()
    stop_on_signals(stop)
    session = None
    src: ReplaySource | BusSource
    if a.replay:
        src = ReplaySource(views, a.replay, a.speed, loop=a.loop)
        info = {"mode": "replay", "file": str(a.replay), "speed": a.speed}
        size = src.path.stat().st_size / 1e6
        _log("station", f"replaying {src.path} at {a.speed:g}x ({size:.1f} MB, streamed)")
    else:
        session = open_session("client", connect=a.connect, config_file=a.config)
        src = BusSource(views, session, a.stations)
        info = {"mode": "live", "stations": a.stations}
    svc = StationService(views, host, port, token, fps=a.fps, info=info)
    print(f"station: {url(host, port, token)}", file=sys.stderr, flush=True)
    try:
        asyncio.run(svc.serve(stop))
    except OSError as exc:
        raise ValueError(f"cannot listen on {host}:{port}: {exc}") from None
    finally:
        from ..nodes.base import exit_guard

        exit_guard("station")
        src.close()
        if session is not None:
            session.close()
    return 0
