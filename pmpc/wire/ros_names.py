"""ROS graph names as rosserial_python resolves them, so ``cmd_vel`` and ``/cmd_vel`` match.

A rosserial board announces topic and service names as it wrote them in its
firmware: v0.13.1 of the ROSbot firmware says ``cmd_vel``, ``config``,
``range/fr``; the June 2019 firmware says ``/pose`` but ``velocity``. The host
(rosserial_python's ``SerialClient``) hands those strings to rospy, which
resolves a relative name in the node's namespace and a private ``~name``
under the node's own name. For a host in the root namespace a relative and
an absolute spelling are the same topic, so every comparison of names must
go through :func:`resolve_name` (comparing strings is what made the onboard
stack deaf to a stock board).

Pure functions; no ROS needed.
"""

from __future__ import annotations

__all__ = ["ROOT", "DEFAULT_NODE", "resolve_name", "same_name"]

ROOT = "/"
#: rosserial_python's default node name (``rosrun rosserial_python serial_node.py``).
DEFAULT_NODE = "/serial_node"


def _canonical(name: str) -> str:
    """Collapse repeated slashes and drop a trailing one (rospy's canonicalize_name)."""
    parts = [p for p in name.split("/") if p]
    return ("/" if name.startswith("/") else "") + "/".join(parts) if parts else ("/" if name.startswith("/") else "")


def resolve_name(name: str, namespace: str = ROOT, node: str = DEFAULT_NODE) -> str:
    """The global name of ``name`` for a node ``node`` in ``namespace``.

    ``/x`` stays ``/x``; ``x`` becomes ``<namespace>/x``; ``~x`` becomes
    ``<node>/x``. The result is canonical (no doubled or trailing slash).

    >>> resolve_name("cmd_vel"), resolve_name("/cmd_vel"), resolve_name("range/fr", "/robot2")
    ('/cmd_vel', '/cmd_vel', '/robot2/range/fr')
    >>> resolve_name("~status")
    '/serial_node/status'
    """
    if not name:
        return _canonical(namespace) or ROOT
    if name.startswith("/"):
        return _canonical(name)
    if name.startswith("~"):
        return _canonical(f"/{node.strip('/')}/{name[1:]}")
    return _canonical(f"/{namespace.strip('/')}/{name}")


def same_name(a: str, b: str, namespace: str = ROOT) -> bool:
    """Whether ``a`` and ``b`` name the same topic or service for a host in ``namespace``."""
    return resolve_name(a, namespace) == resolve_name(b, namespace)
