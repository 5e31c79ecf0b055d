"""The simulated nozzle bar: N nozzles across the cart at cart x = ``x_cart_m``.

Each nozzle (``edge.mavlink.relay.Nozzle``: relay instance, lateral centre, half width) wets a
band of the bar's width laterally and ``footprint_depth_m`` along the track while its valve is
open; a valve opens and closes ``valve_latency_s`` after it is told to. The same ``Nozzle`` type
drives the daemon's relay mode (``RelaySprayer``), so one bar describes both ends.
"""

from __future__ import annotations

from dataclasses import dataclass

from edge.mavlink.relay import Nozzle


@dataclass(frozen=True)
class NozzleBar:
    nozzles: tuple[Nozzle, ...]
    x_cart_m: float = 0.0
    """Along-track position of the nozzles in the cart frame (0: the cart frame's origin)."""
    footprint_depth_m: float = 0.02
    """Along-track length of the wetted pattern of one open nozzle at an instant."""
    valve_latency_s: float = 0.02
    """Delay from a command to the valve actually opening (and closing)."""

    def __post_init__(self) -> None:
        if not self.nozzles:
            raise ValueError("nozzle bar: needs at least one nozzle")
        if self.footprint_depth_m < 0 or self.valve_latency_s < 0:
            raise ValueError(
                f"nozzle bar: footprint_depth_m and valve_latency_s must be >= 0, got "
                f"{self.footprint_depth_m}, {self.valve_latency_s}"
            )
        relays = [n.relay_instance for n in self.nozzles]
        if len(set(relays)) != len(relays):
            raise ValueError(f"nozzle bar: relay instances must be unique, got {relays}")

    @classmethod
    def evenly(
        cls,
        *,
        count: int,
        width_m: float,
        centre_y_m: float = 0.0,
        first_relay: int = 0,
        x_cart_m: float = 0.0,
        footprint_depth_m: float = 0.02,
        valve_latency_s: float = 0.02,
    ) -> NozzleBar:
        """``count`` nozzles tiling centre ± width/2 (cart y) in equal bands, relays first_relay, +1, ..."""
        if count < 1 or not width_m > 0:
            raise ValueError(f"nozzle bar: need count >= 1 and width_m > 0, got {count}, {width_m}")
        band = width_m / count
        nozzles = tuple(
            Nozzle(
                relay_instance=first_relay + i,
                y_cart_m=centre_y_m - width_m / 2 + band * (i + 0.5),
                half_width_m=band / 2,
            )
            for i in range(count)
        )
        return cls(
            nozzles=nozzles,
            x_cart_m=x_cart_m,
            footprint_depth_m=footprint_depth_m,
            valve_latency_s=valve_latency_s,
        )

    @property
    def y_range_m(self) -> tuple[float, float]:
        """Lateral extent the bar covers (cart y, m)."""
        return (
            min(n.y_cart_m - n.half_width_m for n in self.nozzles),
            max(n.y_cart_m + n.half_width_m for n in self.nozzles),
        )

    @property
    def width_m(self) -> float:
        lo, hi = self.y_range_m
        return hi - lo

    def index_of_relay(self, relay_instance: int) -> int | None:
        for i, n in enumerate(self.nozzles):
            if n.relay_instance == relay_instance:
                return i
        return None

    def covering(self, *, y_m: float, radius_m: float) -> tuple[int, ...]:
        """Indices of the nozzles whose band overlaps [y - r, y + r] (as ``relay.nozzles_for``)."""
        return tuple(
            i
            for i, n in enumerate(self.nozzles)
            if n.half_width_m > 0 and abs(n.y_cart_m - y_m) < n.half_width_m + radius_m
        )

    def to_dict(self) -> dict[str, object]:
        return {
            "x_cart_m": self.x_cart_m,
            "footprint_depth_m": self.footprint_depth_m,
            "valve_latency_s": self.valve_latency_s,
            "nozzles": [
                {
                    "relay": n.relay_instance,
                    "y_cart_m": round(n.y_cart_m, 5),
                    "half_width_m": round(n.half_width_m, 5),
                }
                for n in self.nozzles
            ],
        }
