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
