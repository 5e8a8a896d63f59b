"""False alarms out by physics (issue 21 §3): the demo's site and script, its machines and
its distractors (birds, a person, rain and lens droplets, a car, cloud shadows, headlights)
posted as a naive NVR reports them, run for 30 minutes of script time at accelerated time
(no wall-clock waiting) through an in-process app on a temporary SQLite database, twice:
with the physics gate (the default) and with PITWATCH_PHYSICS_GATE=false.

Printed per run: alarms and incidents opened, of them false (a distractor's track),
whether every scripted real excursion opened its alarm and incident, the detections by
plausibility verdict per truth class; and, on the gated run's rendered frames, the motion
detector's classifier (app/detect/motion.py with app/detect/classify.py) against the
scenario's truth for the machines at 1-3 km and the distractors.

Run: python3 benchmarks/false_alarms.py [--minutes 30] [--interval 2] [--seed 7] [--no-motion]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.db.alarm_models import Alarm, Incident
from app.db.detection_models import Track
from app.db.migrate import upgrade
from app.demo.distractors import script
from app.demo.render import world_for
from app.demo.scenario import CAMERAS, machines
from app.demo.simulator import Simulator
from app.demo.site import ensure_site
from app.main import create_app
from tests.conftest import ADMIN, make_settings

# the scripted real excursions: each machine and the alarm kinds that say it left the rules
# (the trucks TR-1, TR-2 haul out of the licence too, but a truck is no mining class)
EXCURSIONS = {
    "EX-1": ("cross_border", "near_boundary"),  # across Dongkeng's eastern boundary
    "EX-2": ("expired_licence",),  # digging in Xishan's expired licence
    "EX-3": ("below_floor",),  # on Beiling's bench under the licence floor
}
LEGAL = ("BD-1", "TR-1", "TR-2")  # no alarm expected
KINDS = {m.name: m.cls for m in machines()}


@dataclass
class Record:
    """What one run saw: per posted object its truth and verdict; frames for motion."""

    verdicts: dict[str, Counter[str]] = field(default_factory=lambda: defaultdict(Counter))
    alarming: Counter[str] = field(default_factory=Counter)  # located outside the rules
    posted: Counter[str] = field(default_factory=Counter)
    machines: dict[str, Counter[str]] = field(default_factory=lambda: defaultdict(Counter))
    confusion: dict[str, Counter[str]] = field(default_factory=lambda: defaultdict(Counter))


class Uplink:
    """The simulator's uplink posting each batch to the in-process app and recording the
    answer per object against the truth (machine names; the distractors' NVR tracks)."""

    def __init__(self, client: TestClient, rec: Record, motion: MotionCheck | None) -> None:
        self.client, self.rec, self.motion = client, rec, motion
        self.sim: Simulator | None = None

    def truth(self, track_id: str) -> str:
        """What an object of a batch truly is."""
        assert self.sim is not None
        return KINDS.get(track_id) or self.sim.truth.get(track_id, "?")

    def send(self, item: Any) -> None:
        """POST one camera's batch; record the verdicts (and run the motion check)."""
        if self.motion is not None and self.sim is not None:
            self.motion.frame(self, item)
        if not item.objects:
            return
        r = self.client.post(
            "/api/v1/detections",
            headers=ADMIN,
            json={
                "camera_id": item.camera_id,
                "captured_at": item.captured_at,
                "ptz": item.ptz,
                "objects": item.objects,
            },
        )
        assert r.status_code < 300, r.text
        for obj, det in zip(item.objects, r.json()["detections"], strict=True):
            cls = self.truth(obj["track_id"])
            self.rec.posted[cls] += 1
            verdict = det.get("plausibility") or f"unjudged ({det['status']})"
            self.rec.verdicts[cls][verdict] += 1
            if obj["track_id"] in KINDS:
                self.rec.machines[obj["track_id"]][verdict] += 1
            if det["relation"] not in ("inside", "uncertain", "ignored", "unlocated"):
                self.rec.alarming[cls] += 1


class MotionCheck:
    """The motion detector with its blob classifier on each camera's rendered frames,
    matched to the objects the frame truly shows."""

    def __init__(self) -> None:
        from app.detect.classify import BlobClassifier
        from app.detect.motion import MotionDetector

        self.make = lambda: MotionDetector(classifier=BlobClassifier())
        self.det: dict[int, Any] = {}
        self.view: dict[int, tuple[float, float, float]] = {}

    def frame(self, up: Uplink, item: Any) -> None:
        """Detect on one frame; count each true object's predicted class."""
        cid, ptz = item.camera_id, item.ptz
        key = (round(ptz["pan"], 3), round(ptz["tilt"], 3), round(ptz["zoom"], 3))
        if ptz.get("moving") or self.view.get(cid) != key:
            self.det[cid] = self.make()  # a new view: learn its background again
            self.view[cid] = key
            if ptz.get("moving"):
                return
        img = cv2.imdecode(np.frombuffer(item.jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert up.sim is not None
        t = up.sim.t_now
        boxes = self.det[cid].detect(img, t)
        if self.det[cid].frames <= self.det[cid].warmup_frames:
            return
        k = up.sim.cams.index(next(c for c in up.sim.cams if c.camera_id == cid))
        spec = CAMERAS[k]
        fleet = {m.name: m for m in up.sim.fleet}
        for obj in item.objects:
            name, truth = obj["track_id"], up.truth(obj["track_id"])
            if name in fleet:
                e, n = fleet[name].at(t)
                if not 1000.0 <= math.hypot(e - spec.e, n - spec.n) <= 3000.0:
                    continue
            got = _match(obj["bbox"], boxes)
            pred = "missed" if got is None else (got.cls or "unknown")
            up.rec.confusion[truth][pred] += 1


def _match(bbox: list[float], boxes: list[Any]) -> Any | None:
    """The detected box overlapping a true box most (its centre within it, 2 px grown)."""
    x1, y1, x2, y2 = bbox
    best, score = None, 0.0
    for b in boxes:
        bx1, by1, bx2, by2 = b.bbox
        cx, cy = (bx1 + bx2) / 2, (by1 + by2) / 2
        if not (x1 - 2 <= cx <= x2 + 2 and y1 - 2 <= cy <= y2 + 2):
            continue
        iw = max(0.0, min(x2, bx2) - max(x1, bx1) + 1)
        ih = max(0.0, min(y2, by2) - max(y1, by1) + 1)
        if iw * ih >= score:
            best, score = b, iw * ih
    return best


@dataclass
class Outcome:
    """A run's alarms and incidents, attributed."""

    alarms: list[tuple[str, str, str]]  # (track name, truth class, kind)
    incidents: list[tuple[list[str], str]]  # (track names, kind)
    seconds: float
    frames: int


def run(
    minutes: float, interval: float, seed: int, gate: bool, motion: bool, rec: Record
) -> Outcome:
    """One scripted run of the demo at accelerated time."""
    world = world_for(dug=True)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        url = f"sqlite:///{tmp / 'bench.db'}"
        upgrade(url)
        t0 = datetime.now(UTC).replace(microsecond=0) - timedelta(minutes=minutes + 1)
        settings = make_settings(url, tmp, run_worker=False, physics_gate=gate)
        started = time.perf_counter()
        with TestClient(create_app(settings)) as c:
            c.headers.update(ADMIN)
            ids = ensure_site(c, world, t0 - timedelta(days=3))
            up = Uplink(c, rec, MotionCheck() if motion else None)
            items = script(seed)
            sim = Simulator(world, ids.camera_ids, up, interval_s=interval, distractors=items)  # type: ignore[arg-type]
            up.sim = sim
            for k in range(int(minutes * 60 / interval)):
                sim.tick(k * interval, t0 + timedelta(seconds=k * interval))
        seconds = time.perf_counter() - started
        truth = dict(sim.truth)
        engine = create_engine(url)
        with Session(engine) as s:
            names = {t.id: t.client_track_id for t in s.scalars(select(Track))}
            alarms = []
            for a in s.scalars(select(Alarm).order_by(Alarm.id)):
                name = names.get(a.track_id, "(camera)") if a.track_id else "(camera)"
                alarms.append((name, KINDS.get(name) or truth.get(name, "?"), a.kind))
            incidents = [
                ([names.get(t, "?") for t in (i.track_ids or [])], i.kind)
                for i in s.scalars(select(Incident).order_by(Incident.id))
            ]
        engine.dispose()
    return Outcome(alarms, incidents, seconds, sim.frames)


def report(label: str, out: Outcome, rec: Record, distractor_classes: set[str]) -> None:
    """Print one run's figures."""
    false = [a for a in out.alarms if a[1] in distractor_classes]
    false_inc = [i for i in out.incidents if i[0] and all(KINDS.get(n) is None for n in i[0])]
    print(f"\n== {label}: {out.frames} frames in {out.seconds:.0f} s")
    print(f"alarms opened: {len(out.alarms)}, false (a distractor's track): {len(false)}")
    for a in false:
        print(f"   false: track {a[0]} ({a[1]}) {a[2]}")
    mixed = [i for i in out.incidents if any(KINDS.get(n) is None for n in i[0])]
    print(
        f"incidents opened: {len(out.incidents)}, false (only distractor tracks): "
        f"{len(false_inc)}, with a distractor's track: {len(mixed)}"
    )
    for name, kinds in EXCURSIONS.items():
        got = sorted({a[2] for a in out.alarms if a[0] == name})
        inc = any(name in i[0] for i in out.incidents)
        ok = bool(set(got) & set(kinds)) and inc
        print(f"   excursion {name}: {'yes' if ok else 'NO'} (alarms {got}, incident {inc})")
    for name in LEGAL:
        got = sorted({a[2] for a in out.alarms if a[0] == name})
        print(f"   legal {name}: alarms {got or 'none'}")
    print("detections by verdict per truth class (posted; located outside the rules):")
    for cls in sorted(rec.verdicts):
        v = ", ".join(f"{k} {n}" for k, n in sorted(rec.verdicts[cls].items()))
        print(f"   {cls:10s} {rec.posted[cls]:5d} ({rec.alarming[cls]} alarming): {v}")
    print("real machines by verdict:")
    for name in sorted(rec.machines):
        v = ", ".join(f"{k} {n}" for k, n in sorted(rec.machines[name].items()))
        print(f"   {name:10s} {v}")


def report_motion(rec: Record) -> None:
    """Print the classifier's confusion matrix and its share correct."""
    if not rec.confusion:
        return
    cols = ["excavator", "truck", "unknown", "missed"]
    print("\nmotion classifier vs truth (rows: truth; machines at 1-3 km, every distractor)")
    print("   " + " " * 10 + "".join(f"{c:>11s}" for c in cols))
    ok = total = 0
    for cls in sorted(rec.confusion):
        row = rec.confusion[cls]
        print("   " + f"{cls:10s}" + "".join(f"{row.get(c, 0):11d}" for c in cols))
        want = cls if cls in ("excavator", "truck") else "unknown"
        if cls == "bulldozer":
            continue  # neither excavator nor truck: reported, not scored
        seen = sum(n for c, n in row.items() if c != "missed")
        ok += row.get(want, 0)
        total += seen
    if total:
        print(
            f"   correct of the detected (excavator / truck / other=unknown): {ok}/{total} "
            f"= {ok / total:.1%}"
        )


def main() -> None:
    """Run the two configurations and print."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--interval", type=float, default=2.0, help="script seconds per frame")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--no-motion", action="store_true", help="skip the classifier check")
    ap.add_argument("--gate", choices=("both", "on", "off"), default="both")
    a = ap.parse_args()
    classes = {d.cls for d in script(a.seed)}
    print(
        f"demo script: {a.minutes:g} min, a frame every {a.interval:g} s per camera, seed {a.seed}"
    )
    figures = {}
    for gate in {"both": (True, False), "on": (True,), "off": (False,)}[a.gate]:
        rec = Record()
        out = run(a.minutes, a.interval, a.seed, gate, gate and not a.no_motion, rec)
        report(f"physics gate {'on' if gate else 'off'}", out, rec, classes)
        if gate:
            report_motion(rec)
        figures[gate] = sum(1 for x in out.alarms if x[1] in classes)
    print(
        "\nfalse alarms: "
        + ", ".join(f"gate {'on' if g else 'off'} {n}" for g, n in figures.items())
    )


if __name__ == "__main__":
    main()
