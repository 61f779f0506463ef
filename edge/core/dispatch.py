"""One value handed to the handler registered for its type: the core's inputs (`Core.handle`) and a flight
log's records (`hil.replay.flight.read_bag`) are routed this way rather than by a chain of isinstance tests.

The lookup is by the value's exact type, one dict access; a subclass of a registered type is routed as
its nearest registered base (found once, then remembered). A value of a type with no handler is passed
over: `route` says whether it was handled.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

Handler = Callable[[Any], object]


class TypeRouter:
    """type -> handler; `route(x)` calls the handler of x's type with x."""

    __slots__ = ("_routes",)

    def __init__(self, routes: Mapping[type, Handler]) -> None:
        self._routes: dict[type, Handler | None] = dict(routes)

    def route(self, x: object) -> bool:
        """Hand `x` to its type's handler; False (nothing done) when no handler takes its type."""
        cls = type(x)
        try:
            handler = self._routes[cls]
        except KeyError:
            handler = next((h for base in cls.__mro__[1:] if (h := self._routes.get(base)) is not None), None)
            self._routes[cls] = handler
        if handler is None:
            return False
        handler(x)
        return True
