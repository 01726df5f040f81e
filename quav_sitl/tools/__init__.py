"""The stack's tools: the `quav` command, `quav up`, router, recorder, alerts client, process and zenoh
helpers."""
