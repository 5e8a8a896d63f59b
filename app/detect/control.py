"""The detector side of a camera's command channel: long-poll the server for "look there"
moves and patrol changes (GET /cameras/{id}/commands/next), carry them out on the head, and
report each result; run the camera's patrol (presets with dwell times) and return to it
`resume_after_s` after a move. Used by `pitwatch detect --onvif` and by the demo's towers."""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import httpx

Log = Callable[..., None]
POLL_S = 20.0  # long-poll this long per request
ERROR_BACKOFF_S = (1.0, 30.0)  # after a failed poll: doubling from 1 s up to 30 s
REPORT_TRIES = 4  # a result is sent again after 1, 2, 4 s (the server takes it once)
PATROL_REFRESH_S = 300.0  # the patrol is read again this often (a new calibration's values)


class Head(Protocol):
    """What the controller drives."""

    def goto(
        self, ptz: dict[str, float], raw: dict[str, float] | None, hold_s: float | None
    ) -> None:
        """Move to a native reading (`raw`: the same in the head's ONVIF values); `hold_s`:
        a "look there" move, to be held that long before the patrol resumes."""

    def position(self) -> dict[str, Any] | None:
        """The head's reading now (for the result), or None."""


class Channel:
    """The server's command endpoints for one camera."""

    def __init__(self, base_url: str, api_key: str, camera_id: int) -> None:
        self.camera_id = camera_id
        self.http = httpx.Client(
            base_url=base_url.rstrip("/") + f"/api/v1/cameras/{camera_id}",
            headers={"Authorization": f"Bearer {api_key}"},
            timeout=POLL_S + 15.0,
        )

    def next(self, wait_s: float) -> dict[str, Any] | None:
        """The next command (None after `wait_s` with none)."""
        r = self.http.get("/commands/next", params={"wait_s": round(max(0.0, wait_s), 2)})
        if r.status_code == 204:
            return None
        r.raise_for_status()
        return r.json()  # type: ignore[no-any-return]

    def report(
        self, command_id: int, ok: bool, error: str | None, ptz: dict[str, Any] | None
    ) -> None:
        """Tell the server what became of a command."""
        body = {"ok": ok, "error": error, "ptz": ptz}
        self.http.post(f"/commands/{command_id}/result", json=body).raise_for_status()

    def patrol(self) -> dict[str, Any]:
        """The camera's patrol as stored."""
        r = self.http.get("/commands/patrol")
        r.raise_for_status()
        return r.json()  # type: ignore[no-any-return]

    def close(self) -> None:
        """Close the connection."""
        self.http.close()


@dataclass
class Patrol:
    """The patrol being run: which stop is next and when."""

    presets: list[dict[str, Any]] = field(default_factory=list)
    enabled: bool = False
    resume_after_s: float = 300.0
    index: int = 0
    next_at: float = 0.0  # clock time of the next stop
    hold_until: float = 0.0  # a move holds the patrol until then

    def load(self, p: dict[str, Any], now: float) -> None:
        """Take a new patrol. A patrol that was running goes on at the same stop number and
        time (an edit does not yank the camera mid-dwell); a new or re-enabled one starts
        from its first stop (after any hold)."""
        was = self.enabled
        self.presets = list(p.get("presets") or [])
        self.enabled = bool(p.get("enabled")) and bool(self.presets)
        self.resume_after_s = float(p.get("resume_after_s", self.resume_after_s))
        if not was or not self.presets:
            self.index, self.next_at = 0, now
        else:
            self.index %= len(self.presets)

    def due(self, now: float) -> dict[str, Any] | None:
        """The stop to move to now, if one is due (and advance)."""
        if not self.enabled or now < self.hold_until or now < self.next_at:
            return None
        stop = self.presets[self.index % len(self.presets)]
        self.index = (self.index + 1) % len(self.presets)
        self.next_at = now + float(stop["dwell_s"])
        return stop

    def wait(self, now: float) -> float:
        """Seconds until something is due."""
        if not self.enabled:
            return POLL_S
        return max(0.0, max(self.hold_until, self.next_at) - now)


class Controller:
    """Polls the channel and drives the head; `run_patrol=False` leaves the patrol to the
    head itself (the demo's towers run theirs on script time) and hands it the changes."""

    def __init__(
        self,
        channel: Channel,
        head: Head,
        run_patrol: bool = True,
        clock: Callable[[], float] = time.monotonic,
        log: Log = print,
        on_patrol: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        self.channel, self.head, self.run_patrol = channel, head, run_patrol
        self.clock, self.log, self.on_patrol = clock, log, on_patrol
        self.patrol = Patrol()
        self.stop_event = threading.Event()
        self.moved = threading.Event()  # set after every move: the loop sends a still frame
        self.done: list[dict[str, Any]] = []  # commands carried out (newest last, 100 kept)
        self._thread: threading.Thread | None = None
        self._loaded = not run_patrol

    def start(self) -> Controller:
        """Load the patrol and poll in a thread."""
        self._thread = threading.Thread(target=self._run, name="pitwatch-control", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop polling (the current long-poll ends by itself)."""
        self.stop_event.set()
        self.channel.close()

    def _move(
        self, ptz: dict[str, float], raw: dict[str, float] | None, hold_s: float | None = None
    ) -> None:
        """Move the head and note it."""
        self.head.goto(ptz, raw, hold_s)
        self.moved.set()

    def handle(self, cmd: dict[str, Any]) -> None:
        """Carry out one command and report it (the report retried: the server takes one)."""
        now = self.clock()
        try:
            if cmd["kind"] == "goto":
                resume = cmd.get("resume_after_s")
                hold = self.patrol.resume_after_s if resume is None else float(resume)
                self._move(cmd["ptz"], cmd.get("raw"), hold)
                self.patrol.hold_until = now + hold
                self.patrol.next_at = now + hold  # then the patrol goes on where it was
            elif cmd["kind"] == "patrol":
                self.patrol.load(cmd["target"], now)
                if self.on_patrol is not None:
                    self.on_patrol(cmd["target"])
            else:
                raise ValueError(f"unknown command kind {cmd['kind']!r}")
        except Exception as exc:  # any failure is reported; the loop goes on
            self.log(f"command {cmd.get('id')} failed: {exc}", file=sys.stderr)
            self._report(cmd["id"], False, str(exc)[:2000], None)
            return
        try:
            where = self.head.position() if cmd["kind"] == "goto" else None
        except Exception as exc:  # the move went out; where it ended is unknown
            self.log(f"command {cmd.get('id')}: position unknown: {exc}", file=sys.stderr)
            where = None
        self._report(cmd["id"], True, None, where)
        self.done = [*self.done[-99:], cmd]

    def _report(self, cid: int, ok: bool, error: str | None, ptz: dict[str, Any] | None) -> None:
        """Send a result, again after 1, 2, 4 s while the server cannot be reached."""
        for attempt in range(REPORT_TRIES):
            try:
                self.channel.report(cid, ok, error, ptz)
                return
            except httpx.HTTPStatusError as exc:
                if exc.response.status_code < 500:
                    self.log(f"command {cid}: result refused: {exc}", file=sys.stderr)
                    return
            except httpx.HTTPError:
                pass
            if self.stop_event.wait(2.0**attempt):
                return
        self.log(f"command {cid}: the result could not be sent", file=sys.stderr)

    def _run(self) -> None:
        """Poll until stopped; failures back off and are logged once until they clear; the
        patrol is read again after an outage (an edit may have expired meanwhile) and every
        PATROL_REFRESH_S."""
        backoff, failing = ERROR_BACKOFF_S[0], False
        loaded_at = 0.0
        while not self.stop_event.is_set():
            try:
                if self.run_patrol and (
                    not self._loaded or self.clock() - loaded_at >= PATROL_REFRESH_S
                ):
                    self.patrol.load(self.channel.patrol(), self.clock())
                    self._loaded, loaded_at = True, self.clock()
                stop = self.patrol.due(self.clock()) if self.run_patrol else None
                if stop is not None:
                    self._move(
                        {k: float(stop[k]) for k in ("pan", "tilt", "zoom")}, stop.get("raw")
                    )
                wait = min(POLL_S, self.patrol.wait(self.clock())) if self.run_patrol else POLL_S
                cmd = self.channel.next(wait)
                if cmd is not None:
                    self.handle(cmd)
                if failing:
                    self.log("command channel: reachable again", file=sys.stderr)
                backoff, failing = ERROR_BACKOFF_S[0], False
            except Exception as exc:  # a bad answer, a refused move: logged, never fatal
                if self.stop_event.is_set():
                    return
                if not failing:
                    self.log(f"command channel: {exc}; retrying", file=sys.stderr)
                failing = True
                self._loaded = not self.run_patrol  # read the patrol again once back
                self.stop_event.wait(backoff)
                backoff = min(ERROR_BACKOFF_S[1], backoff * 2)
