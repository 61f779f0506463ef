"""TypeRouter: a value goes to its type's handler, a subclass to its nearest registered base."""

from __future__ import annotations

from edge.core.dispatch import TypeRouter


class Base:
    pass


class Child(Base):
    pass


class Other:
    pass


def test_each_value_reaches_its_types_handler_and_an_unknown_type_is_passed_over() -> None:
    seen: list[tuple[str, object]] = []
    router = TypeRouter({int: lambda x: seen.append(("int", x)), Base: lambda x: seen.append(("base", x))})
    child, base = Child(), Base()
    assert router.route(3) and router.route(base) and router.route(child) and router.route(child)
    assert not router.route(Other()) and not router.route("s")
    assert seen == [("int", 3), ("base", base), ("base", child), ("base", child)]
    # bool is an int: routed as its nearest registered base, as isinstance would
    assert router.route(True) and seen[-1] == ("int", True)
