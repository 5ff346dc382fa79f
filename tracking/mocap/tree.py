"""Checks of a skeleton's tree, iterative (the depth of a file's hierarchy is the file's choice).

:func:`parents_first` orders the bones of an ASF file so that every parent comes before its
children, detecting a cycle or a chain deeper than :data:`MAX_DEPTH`; :func:`check_links` checks
that the joints a rig relies on hang where it expects them (an elbow under its shoulder, a
shoulder somewhere under the chest), so that a doctored skeleton is refused instead of converted
into wrong poses.
"""

from __future__ import annotations

from collections.abc import Sequence

from gcmfa.errors import InputError

MAX_DEPTH = 64
"""The deepest chain of joints or bones a mocap hierarchy may have (the shipped ones: 8 to 11)."""


def parents_first(parents: Sequence[int], names: Sequence[str], where: str, what: str) -> list[int]:
    """Indices of the joints in an order where every parent comes before its children.

    Walks from each joint towards the root (depth first, iteratively), so for an acyclic tree the
    order is that of a recursive post-order walk over the parents.

    Args:
      parents: each joint's parent index, -1 for the root.
      names: the joint names (for the messages).
      where: the file (for the messages).
      what: ``bone`` or ``joint`` (for the messages).

    Raises:
      InputError: a joint that is its own ancestor, a chain deeper than :data:`MAX_DEPTH`.
    """
    order: list[int] = []
    depth: dict[int, int] = {}
    for b in range(len(parents)):
        chain: list[int] = []
        on_chain: set[int] = set()
        x = b
        while x >= 0 and x not in depth:
            if x in on_chain:
                raise InputError(
                    f"{where}: cyclic hierarchy: {what} {names[x]!r} is its own ancestor"
                )
            chain.append(x)
            on_chain.add(x)
            x = parents[x]
        base = -1 if x < 0 else depth[x]
        for k, y in enumerate(reversed(chain)):
            depth[y] = base + 1 + k
            order.append(y)
        if chain and depth[chain[0]] > MAX_DEPTH:
            raise InputError(f"{where}: hierarchy deeper than {MAX_DEPTH} {what}s")
    return order


def check_links(
    names: Sequence[str],
    parents: Sequence[int],
    direct: Sequence[tuple[str, str]],
    under: Sequence[tuple[str, str]],
    where: str,
    kind: str,
) -> None:
    """Each ``(child, parent)`` of ``direct`` is a parent link, each of ``under`` an ancestor link.

    Raises:
      InputError: naming the first joint that hangs elsewhere (a skeleton the ``kind`` rig cannot
        map onto the shared tree).
    """
    index = {n: k for k, n in enumerate(names)}
    for child, parent in direct:
        p = parents[index[child]]
        if p < 0 or names[p] != parent:
            got = "the root" if p < 0 else repr(names[p])
            raise InputError(
                f"{where}: joint {child!r} hangs under {got}, the {kind} skeleton has it under "
                f"{parent!r}"
            )
    for child, ancestor in under:
        x, steps = parents[index[child]], 0
        while x >= 0 and names[x] != ancestor and steps <= len(names):
            x, steps = parents[x], steps + 1
        if x < 0 or steps > len(names):
            raise InputError(
                f"{where}: joint {child!r} does not hang under {ancestor!r} as in the {kind} "
                "skeleton"
            )
