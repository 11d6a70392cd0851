"""The radio scene: UEs, gNB, channel and the UAV's two antennas → baseband at the antenna ports.

``UavPose`` (defined in ``rf_emulator.pose``) is re-exported here, as docs/architecture.md names it.
"""

from __future__ import annotations

from .pose import UavPose, body_to_enu

__all__ = ["UavPose", "body_to_enu"]
