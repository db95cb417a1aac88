"""The plant emulator: an integrator over railc_hil.model and the device personalities it wears.

It never imports ``drivers``: a HIL test is honest only when the two sides share nothing but
the wire protocol and its data files.
"""

import railc_hil  # noqa: F401  (installs the choice of the tick path's build before a module of this package is found)
