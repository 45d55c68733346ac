"""The one reader of parameter files: every problem one line naming the file and the table,
every shipped file loading, and no second TOML reader in the project."""

from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

from canbench.firmware.ckbot.config import FirmwareConfigError, load_firmware_params
from canbench.firmware.drive.config import DriveConfigError, load_drive_config
from canbench.firmware.supervisor.config import load_supervisor_config
from canbench.plant.ckbot.edge_roll import load_edge_roll_params
from canbench.plant.ckbot.servo_module import load_servo_params
from canbench.plant.ckbot.wheel_module import load_wheel_params
from canbench.plant.ckbot.whole_arm import load_whole_arm_params
from canbench.plant.config_file import ConfigError, ConfigFile
from canbench.plant.gripper.config import GripperConfigError, load_gripper_config
from canbench.plant.motors import MotorConfigError, load_motor_params
from canbench.tools.benches.whole_arm_host import load_planner_params
from canbench.tools.planning.whole_arm_problem import load_settings

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Gains:
    kp: float
    ki: float = 0.0

    def __post_init__(self) -> None:
        if self.kp < 0:
            raise ValueError("kp must be >= 0")


def file_with(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "params.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("text", "dotted", "message"),
    [
        ("[gains]\nkp = 1.0\nkd = 2.0\n", "gains", r"params.toml \[gains\]: unknown keys kd$"),
        ("[gains]\nki = 1.0\n", "gains", r"params.toml \[gains\]: missing keys kp$"),
        ("[gains]\nkp = -1.0\n", "gains", r"params.toml \[gains\]: kp must be >= 0$"),
        ("[other]\n", "gains", r"params.toml \[gains\]: the table is missing$"),
        ("gains = 3\n", "gains", r"params.toml \[gains\]: is not a table$"),
        ("[loop.gains]\nkp = 1\n", "loop.gains", None),
    ],
)
def test_each_problem_is_one_line_naming_the_file_and_the_table(tmp_path, text, dotted, message):
    config = ConfigFile.read("canbench.plant.config", "unused.toml", file_with(tmp_path, text))
    if message is None:
        assert config.build(Gains, dotted) == Gains(kp=1)
        return
    with pytest.raises(ConfigError, match=message) as caught:
        config.build(Gains, dotted)
    assert "\n" not in str(caught.value)


def test_an_unreadable_file_is_one_line_too(tmp_path):
    with pytest.raises(ConfigError, match=r"params.toml: cannot read it: .*line 1"):
        ConfigFile.read("p", "x.toml", file_with(tmp_path, "[gains\n"))
    with pytest.raises(ConfigError, match=r"nosuch.toml: cannot read it"):
        ConfigFile.read("p", "x.toml", tmp_path / "nosuch.toml")


@pytest.mark.parametrize(
    ("load", "kind", "text"),
    [
        (lambda p: load_motor_params("roller", p), MotorConfigError, "[roller]\nmodel = 'x'\n"),
        (lambda p: load_gripper_config(p), GripperConfigError, "[geometry]\n"),
        (lambda p: load_drive_config("left", p), DriveConfigError, "[common]\n[left]\n"),
        (lambda p: load_firmware_params(p), FirmwareConfigError, "[module]\n"),
    ],
)
def test_each_model_names_its_own_files_errors(tmp_path, load, kind, text):
    with pytest.raises(kind, match=r"^\S*params.toml \["):
        load(file_with(tmp_path, text))


def test_every_shipped_parameter_file_loads():
    load_gripper_config()
    load_supervisor_config()
    for instance in ("squeeze", "left", "right"):
        load_drive_config(instance)
    load_firmware_params()
    load_edge_roll_params()
    load_servo_params()
    load_wheel_params()
    for layout in ("two_arms", "thirteen"):
        load_whole_arm_params(layout)
    load_planner_params()
    load_settings()


def test_no_other_module_reads_toml_itself():
    listed = subprocess.run(
        ["git", "ls-files", "*.py"], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout.split()
    readers = [f for f in listed if "tomllib" in (REPO / f).read_text(encoding="utf-8")]
    assert readers == ["hil_tests/test_config_file.py", "plant/config_file.py"]
