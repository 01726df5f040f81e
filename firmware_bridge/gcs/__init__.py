"""The ground-station link: the controller as a PX4-compatible MAVLink vehicle (docs/design.md §5).

- `link`: the endpoints (any pymavlink URLs), MAVLink 2 signing, the tlog;
- `px4`: PX4's custom-mode encoding;
- `params`: the parameter table and protocol (PX4's names, the controller's gains under SMC_/PID_/SE3_);
- `mission`: the mission upload/download protocol;
- `station`: streams, commands, offboard setpoints, alerts → STATUSTEXT; the glue the controller calls.
"""
