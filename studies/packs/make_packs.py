"""Writes studies/packs/tvc2_end_of_life.yaml: the shipped vehicle with its pack at end of life
(SYNTHETIC, derived by energympc.vehicle.ageing.aged_params from energympc/data/tvc2.yaml: every
resistance doubled, capacity 80 %). Run from the repository root:

    python studies/packs/make_packs.py
"""

from pathlib import Path

import yaml

from energympc.io.atomic import write_text
from energympc.vehicle.ageing import aged_params
from energympc.vehicle.parameters import load_params

HEADER = (
    "# SYNTHETIC: the shipped tvc2.yaml with its pack at end of life (resistances x 2, capacity\n"
    "# x 0.8), written by studies/packs/make_packs.py (energympc.vehicle.ageing). Not measured.\n"
)


def end_of_life_text() -> str:
    return HEADER + yaml.safe_dump(aged_params(load_params()).to_dict(), sort_keys=False,
                                   width=200)  # fmt: skip


if __name__ == "__main__":
    out = Path(__file__).with_name("tvc2_end_of_life.yaml")
    write_text(out, end_of_life_text())
    print(f"wrote {out}")
