"""The QUAV SITL plant and the contracts shared by every part of the stack.

Importing this package has no side effects: subsystems live in their own modules
(`quav_sitl.params`, `quav_sitl.schema`, `quav_sitl.recording`, `quav_sitl.zenoh_io`, ...).
"""

__version__ = "0.1.0.dev0"
