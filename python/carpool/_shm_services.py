"""Finding a ``carpool serve`` server's iceoryx2 services: opening the four services of
a server name once its ports exist (a client never creates them), and whether a node
(the server's) is alive. See ``docs/shm-protocol.md`` §1.
"""

from __future__ import annotations

from typing import Any

import iceoryx2 as iox2

from carpool import _shm_layout as L

__all__ = ["node_alive", "open_services"]


def _sname(name: str) -> Any:
    return iox2.ServiceName.new(name)


def open_services(node: Any, names: dict[str, str]) -> tuple[Any, Any, Any, Any] | None:
    """The (request, response, to-server, to-client) services of ``names``
    (:func:`carpool._shm_layout.service_names`) opened by ``node``, once the server's
    ports are on them (a listener on to-server, a subscriber on request, a publisher on
    response); None while they are not there yet (retry until a timeout)."""
    try:
        to_server = node.service_builder(_sname(names["to_server"])).event().open()
        to_client = node.service_builder(_sname(names["to_client"])).event().open()
        req = (
            node.service_builder(_sname(names["request"]))
            .publish_subscribe(iox2.Slice[L.Block64])
            .user_header(L.RequestHeader)
            .open()
        )
        resp = (
            node.service_builder(_sname(names["response"]))
            .publish_subscribe(iox2.Slice[L.Block64])
            .user_header(L.ResponseHeader)
            .open()
        )
    except Exception:  # noqa: BLE001 -- not there yet (any open error): retry until the timeout
        return None
    ready = (
        to_server.dynamic_config.number_of_listeners >= 1
        and req.dynamic_config.number_of_subscribers >= 1
        and resp.dynamic_config.number_of_publishers >= 1
    )
    return (req, resp, to_server, to_client) if ready else None


def node_alive(node_id: int) -> bool:
    """Whether the iceoryx2 node ``node_id`` (a u128, as get-spec's ``server_node_id``)
    is alive."""
    for s in iox2.Node.list(iox2.ServiceType.Ipc, iox2.config.global_config()):
        if isinstance(s, iox2.NodeState.Alive) and s._0.id.value == node_id:
            return True
    return False
