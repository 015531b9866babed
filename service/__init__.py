"""The REST service (``service.app.create_app``); HTTP stays here, numerics in flatten_core."""
