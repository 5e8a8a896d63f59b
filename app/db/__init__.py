"""Persistence: SQLAlchemy 2 models and the queries over them (never commits)."""
