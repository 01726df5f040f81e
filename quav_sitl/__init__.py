"""The QUAV SITL plant and the contracts shared by every part of the stack.

Importing this package has no side effects: subsystems live in their own modules
(`quav_sitl.contracts.params`, `quav_sitl.contracts.schema`, `quav_sitl.contracts.recording`,
`quav_sitl.tools.zenoh_io`, ...).
"""

__version__ = "0.1.0.dev0"
