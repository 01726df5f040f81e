"""The contracts every process shares: telemetry schema, parameters and scenarios, recordings, frames."""
