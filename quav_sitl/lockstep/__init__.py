"""The lockstep link: PX4's simulator protocol between the plant and the firmware (README.md here).

- `codec`: the messages both sides exchange, their constants (message ids, ``fields_updated`` groups,
  modes and flags) and a fast encoder and parser held byte-equal to pymavlink's;
- `core`: `SimulatorCore`, the plant's side of the rules (pairing, stalls, runs and resets, run ids);
- `server`: `quav plant`, the plant's TCP loop around `SimulatorCore`.

The firmware's side is `firmware_bridge.lockstep`, written against this package as its contract.
"""
