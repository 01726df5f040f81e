"""The two wall-clock failsafes of the ground-station link (docs/design.md §2).

- Offboard setpoint loss: the last setpoint is older than COM_OF_LOSS_T
  (``offboard_loss_timeout_s``) → `Commander.setpoints_lost` (COM_OBL_ACT, in the commander).
- Ground-station link loss: no ground-station HEARTBEAT for COM_DL_LOSS_T (``datalink_loss_timeout_s``)
  → NAV_DLL_ACT (``datalink_loss_action``), only while armed, in the air and flying a mode a ground
  station asked for (``mode_by_gcs``). A heartbeat after the loss regains the link.

`Failsafes` holds the two time stamps and takes ``now`` (the caller's monotonic wall time) as an
argument; it has no clock and no sockets.
"""

from __future__ import annotations

import logging

from firmware_bridge import commander as cmdr

log = logging.getLogger("quav.controller.gcs")


class Failsafes:
    """Setpoint and link-loss watch for one vehicle's commander; `check(now)` once per service call."""

    def __init__(self, commander: cmdr.Commander) -> None:
        self.commander = commander
        self.setpoint_s: float | None = None  # wall time of the last offboard setpoint, None: lost
        self.gcs_heartbeat_s: float | None = None  # wall time of the last ground-station HEARTBEAT
        self.link_lost = False

    def gcs_heartbeat(self, now: float) -> bool:
        """A ground station's HEARTBEAT; True when it regains a lost link."""
        regained = self.link_lost
        self.link_lost = False
        self.gcs_heartbeat_s = now
        return regained

    def setpoint(self, setpoint: cmdr.Setpoint, now: float) -> None:
        """An offboard setpoint for the commander, stamped ``now`` for the loss timeout."""
        self.commander.set_setpoint(setpoint)
        self.setpoint_s = now

    def setpoints_live(self, now: float) -> bool:
        timeout = self.commander.settings.offboard_loss_timeout_s
        return self.setpoint_s is not None and now - self.setpoint_s <= timeout

    def check(self, now: float) -> None:
        c = self.commander
        if self.setpoint_s is not None and not self.setpoints_live(now):
            self.setpoint_s = None
            if c.mode == cmdr.MODE_OFFBOARD:
                log.warning("offboard setpoints lost")
            c.setpoints_lost()
        timeout = c.settings.datalink_loss_timeout_s
        if self.gcs_heartbeat_s is not None and not self.link_lost and now - self.gcs_heartbeat_s > timeout:
            self.link_lost = True
            log.warning("ground-station link lost (no heartbeat for %.1f s)", timeout)
            if c.armed and not c.landed and c.mode_by_gcs:
                c.failsafe(c.settings.datalink_loss_action, "ground-station link lost")
