"""Business rules: SQLAlchemy models, pydantic schemas and services, one folder per feature."""
