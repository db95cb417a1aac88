"""railc-hil: robust adaptive iterative learning control for the de-icing robot's three-link arm.

The core package: model, references, learning laws, the loop, the store. It imports no hardware
and nothing from ``drivers`` or ``sim_backend``; backends are found through entry points.
"""

__version__ = "0.1.0"

from railc_hil import compiled as _compiled

_compiled.install()  # before any module of the tick path is looked up: its build is chosen here
