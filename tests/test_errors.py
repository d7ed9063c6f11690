"""A user's mistake ends every command with one clear line and exit code 2, not a traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from semdrive.errors import one_line

REPO = Path(__file__).resolve().parents[1]


def run(*args: str, cwd: Path = REPO) -> tuple[int, list[str]]:
    done = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=300)
    lines = [line for line in (done.stdout + done.stderr).splitlines() if line.strip()]
    return done.returncode, lines


def semdrive(*args: str, cwd: Path = REPO) -> tuple[int, list[str]]:
    return run(sys.executable, "-m", "semdrive.cli", *args, cwd=cwd)


def test_a_file_that_is_not_osm(tmp_path: Path) -> None:
    (tmp_path / "map.osm").write_text("this is not OSM\n")
    (tmp_path / "trace.csv").write_text("time,lat,lon\n0,60.1,24.9\n")
    code, lines = semdrive(
        "match", "--map", "map.osm", "--gps", "trace.csv", "--out", "o.csv", cwd=tmp_path
    )
    assert code == 2 and len(lines) == 1, lines
    assert "map.osm: not a readable OSM file" in lines[0]


def test_an_empty_csv_names_the_file(tmp_path: Path) -> None:
    from test_roadmap import t_junction

    t_junction().write(tmp_path / "t.osm")
    (tmp_path / "empty.csv").write_text("")
    code, lines = semdrive(
        "match", "--map", "t.osm", "--gps", "empty.csv", "--out", "o.csv", cwd=tmp_path
    )
    assert code == 2 and len(lines) == 1, lines
    assert "empty.csv: not a readable CSV trace" in lines[0]


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (("src/train.py", "+experiment=nonexistent"), "available: attention, attention_"),
        (("src/train.py", "+experiment=attention", "trainer.max_epochz=3"), "max_epochz"),
        (("src/train.py", "+experiment=attention", "model/camera=nope"), "model/camera/nope"),
        (("src/evaluate.py", "+experiment=camera", "checkpoint_dir=nowhere"), "no checkpoint"),
    ],
)
def test_hydra_entry_points(args: tuple[str, ...], expected: str) -> None:
    code, lines = run(sys.executable, *args)
    assert code == 2 and len(lines) == 1, lines
    assert expected in lines[0]


def test_stage_config_errors() -> None:
    code, lines = semdrive("shards", "paths.data_dir=data/tiny", "shard_sizee=3")
    assert code == 2 and len(lines) == 1 and "shard_sizee" in lines[0], lines
    code, lines = semdrive("simulate", "world=atlantis")
    assert code == 2 and len(lines) == 1 and "world/atlantis" in lines[0], lines


STAGES = (
    "simulate", "matching", "features", "segmentation", "perception", "shards", "samples",
    "clusters", "fit", "baseline", "drive", "ablation", "report",
)  # fmt: skip


@pytest.mark.parametrize("stage", STAGES)
def test_a_misspelt_key_of_any_stage_is_one_line(stage: str) -> None:
    """A key the stage's config does not have is refused before any work, naming the key."""
    code, lines = semdrive(stage, "world=tiny", "ouput_dir=x")
    assert code == 2 and len(lines) == 1 and "ouput_dir" in lines[0], lines


@pytest.mark.parametrize(
    ("override", "where"),
    [
        ("+drive.stuk_s=3", "drive: unknown key 'stuk_s'"),
        ("+drive.vehicle.wheel_base_m=3", "drive.vehicle: unknown key 'wheel_base_m'"),
        ("+drive.score.lane_center_m=1", "drive.score: unknown key 'lane_center_m'"),
        ("+drive.fault_injection.chapterr=x", "drive.fault_injection: unknown key 'chapterr'"),
    ],
)
def test_a_section_read_into_a_dataclass_refuses_an_added_key(override: str, where: str) -> None:
    """Even a key forced in with `+` (or written into the YAML) is refused where the section
    becomes a dataclass (semdrive.config.known_values), not silently dropped."""
    code, lines = semdrive("drive", "driver=human", "paths.data_dir=/nonexistent", override)
    assert code == 2 and len(lines) == 1 and where in lines[0], lines


def test_world_sections_refuse_a_misspelt_key() -> None:
    from semdrive.world.ego_speed import HumanDriving
    from semdrive.world.traffic_settings import TrafficSettings

    with pytest.raises(ValueError, match=r"world\.traffic: unknown key 'step'"):
        TrafficSettings.from_config({"step": 0.1})
    with pytest.raises(ValueError, match=r"world\.human_driving\.path: unknown key 'smooth_s'"):
        HumanDriving.from_config({"path": {"smooth_s": 1.0}})
    assert TrafficSettings.from_config({"step_s": 0.2}).step_s == 0.2


def test_one_line_folds_hydra_messages() -> None:
    error = ValueError("Could not override 'x'.\nTo append use +x=1\nfull_key: x\nobject_type=dict")
    assert one_line(error) == "Could not override 'x'. To append use +x=1"
