"""Pure geometry and terrain computation: no web framework, no database, no I/O."""
