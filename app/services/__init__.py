"""Use cases: each takes a database session and plain values; none imports FastAPI."""
