"""The bundled vehicle's and the relay's real-time hygiene (sim_vehicle/realtime.py)."""

import gc
import inspect

from sim_vehicle.realtime import freeze_heap


def test_freeze_heap_moves_what_exists_out_of_the_collectors_reach():
    gc.unfreeze()
    before = gc.get_freeze_count()
    held = [[i] for i in range(1000)]  # tracked objects alive at the freeze
    try:
        freeze_heap()
        assert gc.get_freeze_count() >= before + len(held)
        assert all(gc.get_count()[g] == 0 for g in (1, 2))  # a full collection ran first: nothing pending
    finally:
        gc.unfreeze()  # this test process goes on as before


def test_the_vehicle_and_the_relay_freeze_before_they_serve():
    # both entry points call it just before their serve loop (a full collection there, not mid-flight)
    import sim_vehicle.cli
    import sim_vehicle.relay

    assert "freeze_heap()\n        server.run()" in inspect.getsource(sim_vehicle.cli)
    assert "freeze_heap()\n        relay.run(args.duration)" in inspect.getsource(sim_vehicle.relay)
