"""The plant's side of PX4's simulator protocol: the MAVLink codec and the lockstep TCP endpoint."""
