"""The only layer that knows HTTP: thin routers, dependencies, the WebSocket."""
