"""Relocalization in the tracker service and loop detection in the mapper service, as real processes
on loopback (router, one worker, mapper, tracker, REST API; started here, stopped by PID).

The simulator's kidnap scenario (240 frames: a sideways sweep, 1.5 cm per frame, then at frame 144 a
jump of 1.9 m back to the pose of frame 20), fed as every second frame of the sweep, one black frame
(the lens covered while the camera is carried off), then the 26 frames from the jump on, so the
module stays near a minute on two cores. The covered frame makes the jump a kidnap whatever the
pose optimization can do: without it the tracker, matching the jump frame against its reference
keyframe, now often tracks through the 1.9 m jump at the right pose (the pose optimization damps as
g2o does since it converges from far off; before, it came back unmoved and the jump frame was LOST).
Fed at rate max, the tracker must be LOST at the covered frame, relocalize on its replica of the map
within 10 frames and never start a new map; the mapper must run loop detection on every keyframe it maps and accept no loop — after
the jump the camera is relocalized onto the same map, so its new keyframes see the old keyframes'
points (covisible, never loop candidates): there is no loop to close, and one closed would be false.
"""

from __future__ import annotations

import json
import time

import pytest
from needs import import_or_skip
from tum_folders import COVERED, tum_subset

import_or_skip("zenoh", "zenoh", "eclipse-zenoh (the 'services' extra) is not installed")
httpx = pytest.importorskip("httpx", reason="httpx is not installed")

from hetslam.eval import evaluate  # noqa: E402
from hetslam.sim.scenarios import FPS, kidnap_frames  # noqa: E402
from hetslam.store import SqliteStore  # noqa: E402
from hetslam.services.config import load_config  # noqa: E402
from hetslam.services.feed import feed  # noqa: E402
from hetslam.services.health import query_health  # noqa: E402
from hetslam.services.topology import Topology  # noqa: E402

pytestmark = pytest.mark.slow
RUN = "kidnap"
JUMP, BACK = kidnap_frames(240)  # frames of the rendered scenario
FED = list(range(0, JUMP, 2)) + [COVERED] + list(range(JUMP, JUMP + 26))  # rendered frame of each fed frame
FRAMES = len(FED)
COVERED_AT = FED.index(COVERED)  # the fed frame of the covered lens, just before the jump
JUMP_AT = FED.index(JUMP)  # the fed frame of the jump


def _events(log_path, event: str) -> list[dict]:
    out = []
    for line in log_path.read_text(errors="replace").splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if rec.get("event") == event:
            out.append(rec)
    return out


def _health(session) -> dict:
    return {h["service"]: h for h in query_health(session)}


@pytest.fixture(scope="module")
def kidnap(tmp_path_factory, rendered):
    tmp = tmp_path_factory.mktemp("services-kidnap")
    seq = tum_subset(rendered("kidnap"), tmp / "fed", FED)
    topo = Topology(tmp / "topo", workers=1, router_port=0, api_port=0, settings=str(seq / "settings.yaml"))
    try:
        topo.start()
        session = topo.session()
        try:
            summary = feed(session, str(seq), RUN, rate="max")
            # the mapper's last keyframe (and its loop check) is done when the tracker has nothing pending
            deadline = time.monotonic() + 60
            while True:
                h = _health(session)
                if h["tracker"]["runs"][RUN]["keyframes_pending"] == 0 and h["mapper"]["runs"][RUN]["queued"] == 0:
                    break
                assert time.monotonic() < deadline, "the mapper did not finish the run's keyframes"
                time.sleep(0.2)
            time.sleep(0.5)  # the last map update and poses reach the store
            api = httpx.Client(base_url=topo.api_url, timeout=30)
            frames = api.get(f"/runs/{RUN}/trajectory", params={"format": "json", "all_frames": True, "raw": True}).json()["poses"]
            traj = tmp / "services.tum"
            traj.write_text(api.get(f"/runs/{RUN}/trajectory", params={"format": "tum"}).text)
            keyframes = api.get(f"/runs/{RUN}/keyframes").json()["keyframes"]
            health = _health(session)
        finally:
            session.close()
    finally:
        codes = topo.stop()
    assert codes["tracker"] == 0 and codes["mapper"] == 0, codes
    with SqliteStore(topo.db, readonly=True) as store:
        loops = store.loops(RUN)
    yield {"seq": seq, "topo": topo, "summary": summary, "frames": frames, "traj": traj, "keyframes": keyframes,
           "health": health, "loops": loops}


def test_tracker_service_relocalizes_after_the_jump_on_the_same_map(kidnap):
    assert (JUMP, BACK) == (144, 20)
    frames = kidnap["frames"]
    assert [f["frame_index"] for f in frames] == list(range(FRAMES)) and kidnap["summary"].sent == FRAMES
    state = {f["frame_index"]: f["state"] for f in frames}
    assert all(state[i] == "OK" for i in range(15, COVERED_AT)), "the sweep before the jump must be tracked"
    assert state[COVERED_AT] == "LOST"
    back = next(i for i in range(COVERED_AT, FRAMES) if state[i] == "OK")
    assert back - JUMP_AT <= 10, f"relocalized only at fed frame {back}"
    # no new map: nothing initializes again, nothing was reset, the first keyframes are still there
    assert not [f for f in frames if f["frame_index"] > COVERED_AT and f["state"] in ("NOT_INITIALIZED", "INITIALIZING")]
    assert not [f for f in frames if "reset" in f["reason"]]
    assert min(k["timestamp"] for k in kidnap["keyframes"]) < BACK / FPS + 0.5
    logs = kidnap["topo"].logs
    assert len(_events(logs / "mapper.log", "initial map")) == 1
    relocs = _events(logs / "tracker.log", "relocalized")
    assert relocs and relocs[0]["frame"] == back and relocs[0]["inliers"] >= 50, relocs
    assert kidnap["health"]["tracker"]["runs"][RUN]["relocalization"] == {"enabled": True, "relocalizations": len(relocs)}
    recall = sum(state[i] == "OK" for i in range(JUMP_AT, FRAMES)) / (FRAMES - JUMP_AT)
    result = evaluate(kidnap["traj"], kidnap["seq"] / "groundtruth.txt")
    print(f"\nservices kidnap ({FRAMES} fed frames): LOST at the covered frame, relocalized at rendered frame {FED[back]}, "
          f"recall {recall:.3f}, "
          f"ATE {result['ate_rmse_m']:.4f} m ({result['ate_percent']:.3f} %, {result['matched_poses']} poses)")
    assert recall >= 0.9, recall
    assert result["matched_poses"] >= 0.9 * FRAMES and result["ate_percent"] <= 1.0, result


def test_mapper_service_checks_every_keyframe_for_a_loop_and_accepts_no_false_one(kidnap):
    run = kidnap["health"]["mapper"]["runs"][RUN]
    lc = run["loop_closing"]
    assert lc["enabled"] and run["processed_keyframes"] > 0
    # every keyframe local mapping kept went through loop detection (a culled one cannot be a query)
    assert lc["keyframes_checked"] + lc["keyframes_unchecked"] == run["processed_keyframes"], run
    assert lc["keyframes_checked"] >= run["keyframes"] - 2, run  # the two initial keyframes are never queued
    assert lc["candidate_detection_ms_mean"] > 0
    assert lc["loops"] == 0 and lc["loop_keyframes"] == [], lc
    assert kidnap["loops"] == []
    assert _events(kidnap["topo"].logs / "mapper.log", "loop closed") == []


def test_relocalization_and_loop_closing_settings_follow_the_config_layers(tmp_path):
    from hetslam.services.mapper import ENV_PREFIX as MAPPER_ENV
    from hetslam.services.mapper import MapperServiceConfig
    from hetslam.services.mapper import build_parser as mapper_parser
    from hetslam.services.tracker import ENV_PREFIX as TRACKER_ENV
    from hetslam.services.tracker import TrackerServiceConfig
    from hetslam.services.tracker import build_parser as tracker_parser

    def cli(parser, argv):
        return {k: v for k, v in vars(parser().parse_args(argv)).items() if k != "config"}

    # defaults as `hetslam run`: both on
    assert load_config(TrackerServiceConfig, None, TRACKER_ENV, cli(tracker_parser, []), {}).relocalization is True
    assert load_config(MapperServiceConfig, None, MAPPER_ENV, cli(mapper_parser, []), {}).loop_closing is True
    yaml_file = tmp_path / "m.yaml"
    yaml_file.write_text("loop_closing: false\n")
    assert not load_config(MapperServiceConfig, yaml_file, MAPPER_ENV, cli(mapper_parser, []), {}).loop_closing
    on = load_config(MapperServiceConfig, yaml_file, MAPPER_ENV, cli(mapper_parser, []), {"HETSLAM_MAPPER_LOOP_CLOSING": "true"})
    assert on.loop_closing
    off = load_config(MapperServiceConfig, yaml_file, MAPPER_ENV, cli(mapper_parser, ["--no-loop-closing"]),
                      {"HETSLAM_MAPPER_LOOP_CLOSING": "true"})  # fmt: skip
    assert not off.loop_closing
    t = load_config(TrackerServiceConfig, None, TRACKER_ENV, cli(tracker_parser, ["--no-relocalization", "--vocabulary", "v.hsv"]),
                    {"HETSLAM_TRACKER_RELOCALIZATION": "true"})  # fmt: skip
    assert (t.relocalization, t.vocabulary) == (False, "v.hsv")


def test_a_bad_vocabulary_file_stops_either_service_with_a_clear_error(tmp_path):
    import logging

    from hetslam.services.mapper import MapperService, MapperServiceConfig
    from hetslam.services.tracker import TrackerService, TrackerServiceConfig
    from hetslam.vocab.errors import VocabularyFileError

    bad = tmp_path / "bad.hsv"
    bad.write_bytes(b"HSVOCAB\0" + b"\x01" * 20)
    log = logging.getLogger("test")
    # the vocabulary is loaded before the service touches its session or store
    with pytest.raises(VocabularyFileError, match=str(bad)):
        TrackerService(TrackerServiceConfig(vocabulary=str(bad)), None, log)
    with pytest.raises(VocabularyFileError, match=str(bad)):
        MapperService(MapperServiceConfig(vocabulary=str(bad), db=str(tmp_path / "r.db")), None, log)
    assert not (tmp_path / "r.db").exists()
