"""The firmware's side of the lockstep link: over TCP to `quav plant`, and the in-process loopback."""
