"""The lab: tools that fly, measure and attack the product (simulate, demo, bench, campaign, impair, fuzz,
echo, plots, metrics).

The lab may import the product (``companion.*``) and the bundled vehicle (``sim_vehicle``); the product
never imports the lab or the vehicle (``tests/test_architecture.py``). Each tool keeps its command-line
parser next to its engine, as ``main(argv) -> int``.
"""
