"""The PICO paper's own figures on its 20x20 benchmark (Table I; FACTS section 1), for comparisons."""
from __future__ import annotations

DENSITIES = (0.0, 0.1, 0.2, 0.3)
# SR (%) of PICO by agent count, over DENSITIES
PICO_SR = {8: (100, 96, 55, 25), 16: (100, 95, 57, 7), 32: (100, 75, 19, 0), 64: (83, 13, 0, 0)}
# CA (collisions with agents per episode) of PICO, published for 8 agents only
PICO_CA = {8: (0.59, 0.62, 1.31, 2.32)}
PAPER = {"SR": PICO_SR, "CA": PICO_CA}
