"""A recorded flight replayed through fly's perception path (tests/data/replay, made by
tests/make_replay_data.py from the embedded simulator: frames with their capture times, and
the flight's .tlog).

The vehicle flies past the marker turning at 60 deg/s. Each frame reaches the runner late
(after newer ATTITUDE and GLOBAL_POSITION_INT messages, as a real camera's frames do); the
runner geolocates the marker from the pose interpolated at the frame's capture time, which
puts it where the world has it, while the newest pose (what a frame stamped when it was read
got) puts it off by the motion in between. A frame that arrives too late is not a fresh one:
its age goes to the camera watchdog, which holds in a camera state.
"""

from __future__ import annotations

import json
import statistics
from pathlib import Path

import pytest

import markercli.mavlink_link  # noqa: F401  (MAVLink 2 before pymavlink loads)
from markercli import geodesy
from markercli.config import Camera, MarkersConfig, MissionConfig, VehicleConfig
from markercli.fly import marker_fixes
from markercli.frame_sources import FileFrames, Frame
from markercli.mavlink_link import VehicleLink
from markercli.mission_controller import CameraStale, State

DATA = Path(__file__).resolve().parents[1] / "data" / "replay"


class ReplayLink(VehicleLink):
    """A VehicleLink fed from a .tlog instead of its socket: :meth:`advance` hands it the
    vehicle's messages sent up to a vehicle time; its wall clock is that time (vehicle s)."""

    def __init__(self, tlog: Path):
        from pymavlink import mavutil

        super().__init__("udpin:127.0.0.1:0", time_scale=1.0)
        self.t = 0.0
        self._msgs, t_boot = [], 0.0
        mlog = mavutil.mavlink_connection(str(tlog))
        while (msg := mlog.recv_match()) is not None:
            if msg.get_srcSystem() != 1:
                continue  # what fly sent
            if getattr(msg, "time_boot_ms", None) is not None:
                t_boot = msg.time_boot_ms / 1000.0
            self._msgs.append((t_boot, msg))
        self._i = 0

    def _wall(self) -> float:
        return self.t

    def advance(self, t: float) -> None:
        self.t = t
        while self._i < len(self._msgs) and self._msgs[self._i][0] <= t:
            self._handle(self._msgs[self._i][1])
            self._i += 1


class LateClock:
    """The frame source's view of time: frames become available `delay_s` after capture."""

    def __init__(self, link: ReplayLink, delay_s: float):
        self.link, self.delay_s = link, delay_s

    def now(self) -> float:
        return self.link.t - self.delay_s

    def vehicle_time_of(self, wall_s: float) -> float:
        return wall_s


@pytest.fixture
def recorded():
    return json.loads((DATA / "capture.json").read_text())


def _mission(tmp_path, rec, delay_s):
    from markercli.detect import MarkerDetector
    from markercli.flight_log import FlightLog
    from markercli.fly import FlyMission

    c, m = rec["camera"], rec["marker"]
    cam = Camera.from_fov(c["width"], c["height"], c["hfov_deg"])
    mk = MarkersConfig(dictionary=m["dictionary"], size_m=m["size_m"], target_ids=[m["id"]])
    link = ReplayLink(DATA / "flight.tlog")
    frames = FileFrames(DATA / "frames.avi", cam, LateClock(link, delay_s), capture_times_s=rec["capture_time_s"])
    mission = FlyMission(link, frames, MarkerDetector(mk, cam, VehicleConfig()), MissionConfig(),
                         FlightLog(tmp_path / "log"), markers=mk)
    return link, frames, mission


def _marker_error_m(fix, rec) -> float:
    """Horizontal distance (m) from a fix's marker to the world's marker."""
    home, m = rec["home"], rec["marker"]
    vn, ve, _ = geodesy.ned_from_geodetic(fix.vehicle_lat_deg, fix.vehicle_lon_deg, home[2], *home)
    return float(((vn + fix.p_ned_marker_m[0] - m["north_m"]) ** 2 + (ve + fix.p_ned_marker_m[1] - m["east_m"]) ** 2) ** 0.5)


def fixes_of(mission, f):
    """What the mission's loop geolocates in frame f: the pose at f's time stamp."""
    return marker_fixes(f, mission.link.telemetry_at(f.time_s), mission.frames.camera, mission.detector,
                        mission.markers)


def replay_errors(tmp_path, rec, delay_s: float) -> tuple[list[float], list[float], list[float]]:
    """Replay the flight with every frame `delay_s` late: the marker's geolocation error (m) of each
    fix from the pose at capture and from the newest pose (the frame stamped when read), and
    how late each frame was read (vehicle s)."""
    link, frames, mission = _mission(tmp_path, rec, delay_s)
    times = rec["capture_time_s"]
    at_capture, at_read, lags = [], [], []
    t = times[0]
    while t < times[-1] + delay_s + 0.05:
        link.advance(t)
        f = frames.read()
        if f is not None:
            lags.append(link.now() - f.time_s)
            at_capture += [_marker_error_m(x, rec) for x in fixes_of(mission, f)]
            # the same image stamped when it was read (what fly did before): the newest pose
            at_read += [_marker_error_m(x, rec) for x in fixes_of(mission, Frame(f.image, link.now()))]
        t += 0.01
    link.close()
    frames.close()
    return at_capture, at_read, lags


def test_a_late_frame_is_geolocated_with_the_pose_at_its_capture_time(tmp_path, recorded):
    delay_s = 0.25  # the frames reach the runner this late: 5 ATTITUDE messages later
    at_capture, at_read, lags = replay_errors(tmp_path, recorded, delay_s)
    assert len(at_capture) >= 0.8 * len(recorded["capture_time_s"]), "the marker should be found in most frames"
    assert min(lags) > delay_s - 0.02  # every frame was read after newer telemetry had come
    med_capture, med_read = statistics.median(at_capture), statistics.median(at_read)
    assert med_capture < 0.06, at_capture
    assert med_read > 2.0 * med_capture + 0.03, (med_read, med_capture)


def test_a_late_frame_is_not_a_fresh_one(tmp_path, recorded):
    times = recorded["capture_time_s"]
    for delay_s, stale in ((0.3, False), (1.5, True)):
        link, frames, mission = _mission(tmp_path / str(delay_s), recorded, delay_s)
        link.advance(times[0])
        mission.ctl.home = link.home()
        mission.ctl.state = State.APPROACH_VISUAL
        t, obs = times[0], None
        while obs is None or obs.fixes is None:
            link.advance(t)
            obs = mission._observation(None)
            t += 0.01
        # the frame's age is counted from its capture, not from when it was read
        assert obs.frame_age_s == pytest.approx(delay_s, abs=0.02)
        if stale:
            with pytest.raises(CameraStale, match="no new frame for 1.5 s in APPROACH_VISUAL"):
                mission.ctl._watch_camera(obs)
        else:
            mission.ctl._watch_camera(obs)
        link.close()
        frames.close()


def test_geolocate_surveys_an_image_folder_from_the_tlog(tmp_path, recorded, capsys, monkeypatch):
    """`geolocate FOLDER --tlog`: the recorded frames as PNGs with their capture times, the flight's
    .tlog: the marker fused from every frame, where the world has it."""
    import cv2
    import yaml

    from markercli.cli import main
    from markercli.config import save_camera

    monkeypatch.chdir(tmp_path)
    c, m = recorded["camera"], recorded["marker"]
    folder = tmp_path / "frames"
    folder.mkdir()
    cap = cv2.VideoCapture(str(DATA / "frames.avi"))
    rows = ["frame,file,time_s"]
    for k, t in enumerate(recorded["capture_time_s"]):
        ok, img = cap.read()
        assert ok
        cv2.imwrite(str(folder / f"frame_{k:06d}.png"), img)
        rows.append(f"{k},frame_{k:06d}.png,{t}")
    cap.release()
    (folder / "frames.csv").write_text("\n".join(rows) + "\n")
    save_camera(Camera.from_fov(c["width"], c["height"], c["hfov_deg"]), tmp_path / "camera.yaml")
    (tmp_path / "markers.yaml").write_text(yaml.safe_dump({"dictionary": m["dictionary"], "size_m": m["size_m"]}))
    rc = main(["geolocate", str(folder), "--tlog", str(DATA / "flight.tlog"), "--camera", "camera.yaml",
               "--markers", "markers.yaml", "--geojson", "survey.geojson", "--csv", "survey.csv"])
    outp = capsys.readouterr().out
    assert rc in (0, None), outp
    assert "survey: 1 markers" in outp
    (f,) = json.loads((tmp_path / "survey.geojson").read_text())["features"]
    p = f["properties"]
    assert p["id"] == m["id"] and p["sightings"] >= 0.8 * len(recorded["capture_time_s"])
    home = recorded["home"]
    lat, lon = geodesy.offset_ned(home[0], home[1], m["north_m"], m["east_m"])
    err = geodesy.inverse(lat, lon, f["geometry"]["coordinates"][1], f["geometry"]["coordinates"][0])[0]
    from markercli.tlog_poses import TlogPoses

    h_acc = TlogPoses.read(DATA / "flight.tlog").gps_h_acc_m  # the receiver's claim: in sigma_m, as in fly --survey
    assert err < 0.1 and err < p["sigma_m"] and p["sigma_m"] >= (h_acc or 0.0) - 1e-3, (err, p, h_acc)
    assert p["alt"] == pytest.approx(home[2] + m["on_box_m"], abs=0.1)
    assert (tmp_path / "survey.csv").read_text().startswith("id,lat_deg,lon_deg,alt_m,sigma_m,sightings\n7,")
    # a frame outside the log's telemetry is skipped and said so; without --tlog the pose is required
    (folder / "frames.csv").write_text("\n".join(rows + ["99,frame_000000.png,9999.0"]) + "\n")
    rc = main(["geolocate", str(folder), "--tlog", str(DATA / "flight.tlog"), "--camera", "camera.yaml",
               "--markers", "markers.yaml"])
    assert "1 of" in capsys.readouterr().err
