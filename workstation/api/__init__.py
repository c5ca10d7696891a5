"""REST and WebSocket API of the workstation (FastAPI): ``create_app``, the token, the uvicorn thread."""
