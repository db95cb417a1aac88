"""railc-hil: robust adaptive iterative learning control for the de-icing robot's three-link arm.

The core package: model, references, learning laws, the loop, the store. It imports no hardware
and nothing from ``drivers`` or ``sim_backend``; backends are found through entry points.
"""

__version__ = "0.1.0"
