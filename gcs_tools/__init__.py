"""gcs_tools package."""
