"""MAVLink link of the on-cart daemon: spray targets out, autopilot heartbeat, motion and time in.

Modules, one job each:

- ``nutsedge.xml``: the dialect (common.xml plus NUTSEDGE_SPRAY_TARGET, id 52100).
- ``dialect``: generates that XML with pymavlink's mavgen into a cache folder and imports it.
- ``signing``: reads the 32-byte signing key file, refuses one others can read.
- ``timesync``: TIMESYNC offset estimate (pure maths).
- ``relay``: relay timing from ground speed (pure maths) and the per-nozzle COMMAND_LONG sprayer.
- ``link_types``: the values the link takes and gives (``SprayTarget``, ``SendResult``, ...).
- ``frames``: pure helpers: whole frames out of a UDP datagram, motion from a message, target checks.
- ``reader``: ``FrameReader``, the link's incoming frames and the count of those it drops.
- ``commands``: ``CommandTracker``, COMMAND_LONG tickets, ACKs and ack time-outs.
- ``link``: ``MavLink``, the connection the daemon calls (built from the four above).
- ``sim_autopilot``: a small real MAVLink peer for tests and ``nutsedge run``'s default.

Import the submodules directly (``from edge.mavlink.link import MavLink``); this package module
imports nothing so that ``import edge.mavlink`` stays cheap.
"""
