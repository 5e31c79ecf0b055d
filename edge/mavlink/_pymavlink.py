"""The one place this package imports pymavlink.

pymavlink picks MAVLink 1 or 2 when ``pymavlink.mavutil`` is first imported, from the
``MAVLINK20`` environment variable, and it can only sign MAVLink 2 frames. So the variable is
set here, before the import, and every module of ``edge.mavlink`` imports pymavlink through this
module. The link also installs its own MAVLink 2 parser per connection (see ``link.py``), so it
stays MAVLink 2 even if some other code imported ``mavutil`` first.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # must follow the environment variable above

__all__ = ["mavutil"]
