"""One router per concern: flatten, methods, health."""
