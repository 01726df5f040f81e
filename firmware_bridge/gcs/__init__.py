"""The ground-station link: the controller as a PX4-compatible MAVLink vehicle (docs/design.md §5).

- `link`: the endpoints (any pymavlink URLs), MAVLink 2 signing, the tlog;
- `px4`: PX4's custom-mode encoding;
- `params`: the parameter table and protocol (PX4's names, the controller's gains under SMC_/PID_/SE3_);
- `mission`: the mission upload/download protocol;
- `messages`: the outgoing messages, pure functions of the firmware's state;
- `rates`: stream rates (SET_MESSAGE_INTERVAL) and the inbound rate limits;
- `commands`: COMMAND_LONG/INT dispatch, a table from MAV_CMD to handler, and the COMMAND_ACK;
- `setpoints`: offboard setpoints decoded and checked; `failsafe`: setpoint loss and link loss;
- `alerts`: predictor alerts and long texts as STATUSTEXT;
- `station`: `GroundStation`, the glue the controller calls between ticks.
"""
