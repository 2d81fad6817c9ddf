"""The HTTP and WebSocket API, built by :func:`cdmsense.api.app.create_app`."""
