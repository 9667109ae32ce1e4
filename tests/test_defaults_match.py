"""The two programs meet by default: `sim-vehicle` with no arguments sends to where `companion fly` listens, and
both fly the same default seed as `companion demo`."""

from companion.config.companion import DEFAULT_COMPANION_CONFIG, load_companion_config
from companion.lab import demo
from sim_vehicle import cli as vehicle_cli


def _port(url: str) -> tuple[str, int]:
    kind, host, port = url.split(":")
    return host, int(port)


def test_sim_vehicle_without_arguments_serves_the_companion_s_default_endpoint():
    args = vehicle_cli.build_parser().parse_args([])
    comp = load_companion_config(DEFAULT_COMPANION_CONFIG)
    assert args.connect.startswith("udpout:") and comp.link.connect.startswith("udpin:")
    assert _port(args.connect) == _port(comp.link.connect)  # the vehicle sends where the companion listens
    assert args.scenario is None and args.out  # the shipped scenario (a), an output folder of its own


def test_the_default_seeds_agree():
    assert vehicle_cli.build_parser().parse_args([]).seed == demo.build_parser().parse_args([]).seed == 1


def test_companion_fly_without_arguments_flies_the_vehicle_s_default_scenario(tmp_path, monkeypatch, capsys):
    # `sim-vehicle` and `companion fly`, both without arguments, fly the shipped (a) together, each into a folder
    # of its own under runs/
    from pathlib import Path

    from companion.cli import fly
    from sim_vehicle.resources import config_path as vehicle_config_path

    args = fly._parser().parse_args([])
    assert Path(args.scenario).resolve() == Path(vehicle_config_path("scenarios/a.yaml")).resolve()
    assert args.out is None and args.connect is None  # runs/fly-a; link.connect of companion.yaml
    # the default folder: runs/fly-a under the working directory (a bad --set ends the run at exit 3, before the link)
    monkeypatch.chdir(tmp_path)
    assert fly.main(["--set", "session.hover_s=-1"]) == 3
    assert "session.hover_s" in capsys.readouterr().err
    assert (tmp_path / "runs" / "fly-a" / "console.log").exists()
