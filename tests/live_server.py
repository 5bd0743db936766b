"""The test suite's handle on a real server process (cw_server/service/launcher.py)."""
from cw_server.service.launcher import ServerProcess as LiveServer
from cw_server.service.launcher import free_port

__all__ = ["LiveServer", "free_port"]
