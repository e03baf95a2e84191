"""README.md and docs/*.md claims held to what the code does and what the benches measured (issue 23).

Each test reads the sentence as a newcomer reads it, and checks it against the parser, the
bench result file or the code it speaks of."""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path

import pytest

from markercli.errors import InputError
from markercli.mavlink.connections import ACCEPTED_FORMS, parse_connection

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text(encoding="utf-8")
#: what a placeholder in a listed form stands for, when the test parses it
EXAMPLE = {"HOST": "127.0.0.1", "PORT": "14550", "BAUD": "115200", "DEVICE": "/dev/ttyACM0"}


def paragraph(text: str, start: str) -> str:
    """The paragraph of `text` that begins with `start` (up to the next blank line)."""
    i = text.index(start)
    end = text.find("\n\n", i)
    return text[i:end if end >= 0 else len(text)]


def spellings(form: str) -> list[str]:
    """Every way to write `form` (each optional [part] left out or given), placeholders filled in."""
    parts = re.split(r"(\[[^\]]*\])", form)
    options = [[""] + [p[1:-1]] if p.startswith("[") else [p] for p in parts]
    out = []
    for combo in itertools.product(*options):
        s = "".join(combo)
        for name, value in EXAMPLE.items():
            s = s.replace(name, value)
        out.append(s)
    return out


def sitl_forms() -> tuple[list[str], list[str]]:
    """(the forms the README says --sitl takes, the forms it says are refused)."""
    para = paragraph(README, "`--connect` (`--sitl`) takes")
    taken, refused = para.split("Other pymavlink forms", 1)
    refused = refused.split("are refused", 1)[0]  # (the camera sources that follow are no connections)
    def forms(text: str) -> list[str]:
        return [f for f in re.findall(r"`([^`]+)`", text) if ":" in f or f.startswith(("/dev/", "COM"))]

    return forms(taken), forms(refused)


def test_every_connection_form_the_readme_lists_parses():
    taken, refused = sitl_forms()
    assert "any pymavlink connection string" not in README
    assert len(taken) >= 7, taken
    for form in taken:
        for text in spellings(form):
            spec = parse_connection(text)
            assert spec.kind in ("udpin", "udpout", "tcp", "tcpin", "serial"), text
    # and it lists every form the parser names (nothing accepted goes unsaid)
    listed = {f.split(":")[0].split("[")[0] for f in taken}
    for form in ACCEPTED_FORMS:
        assert form.split(":")[0].split("[")[0].split(" ")[0] in listed, form
    assert refused == ["udpbcast:", "mcast:"]
    for prefix in refused:
        with pytest.raises(InputError):
            parse_connection(f"{prefix}127.0.0.1:14550")


def test_the_simulator_vs_sitl_timing_is_worded_as_measured():
    """The sim section gives bench/gcs_timing.py's figures for both (their JSON results), and the share
    by which the mission leg differs; it does not say the two cannot be told apart."""
    sim_section = README[README.index("## Simulate a vehicle"):README.index("```bash", README.index("## Simulate a vehicle"))]
    assert "cannot tell from ArduCopter" not in README and "cannot be told" not in README
    sim = json.loads((ROOT / "bench/results/gcs_timing_sim.json").read_text())["result_s"]
    sitl = json.loads((ROOT / "bench/results/gcs_timing_sitl.json").read_text())["result_s"]
    words = " ".join(sim_section.split())
    for step in ("takeoff_s", "mission_s", "rtl_s"):
        assert f"{sim[step]:.1f} s against" in words and f"{sitl[step]:.1f}" in words, step
    shorter = round(100 * (1 - sim["mission_s"] / sitl["mission_s"]))
    assert shorter == 16 and f"({shorter} % shorter)" in words


def test_capture_time_geolocation_is_said_to_hold_live_too():
    """docs/sim.md no longer says live frames are stamped when read: they carry their capture time."""
    sim_md = " ".join((ROOT / "docs/sim.md").read_text(encoding="utf-8").split())
    claim = "geolocates it with the telemetry interpolated at `time_s`, the capture time"
    after = sim_md[sim_md.index(claim):][:500]
    assert "Only in the simulator" not in after and "stamped when fly reads it" not in after
    assert "A live camera's frame" in after and "TIMESYNC" in after
    src = (ROOT / "markercli/frame_sources.py").read_text(encoding="utf-8")
    assert "latency_s" in src and "buffer timestamp" in src


def test_the_router_and_sweep_sections_say_what_the_code_does():
    from markercli import mavlink_router
    from markercli.sweep import MAX_RUNS

    gcs = " ".join(paragraph(README, "It routes as mavlink-router does").split())
    assert f"within {mavlink_router.DEDUP_WINDOW_S:g} s" in gcs and "0 = broadcast" in gcs
    sweep = " ".join(README[README.index("## Study a mission"):README.index("## Benchmarks")].split())
    assert f"more than {MAX_RUNS:,} runs" in sweep and "`--max-runs N`" in sweep
    assert "`failed/run-N/`" in sweep and "the markercli version" in sweep and "locked" in sweep
