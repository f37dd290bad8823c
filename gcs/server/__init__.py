"""FastAPI app and the session tying link, estimators and subscribers."""
