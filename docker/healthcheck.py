"""Container health check of a hetslam service that answers health queries over Zenoh
(hetslam.services.health): healthy when a process of SERVICE on this container's host answers.

    python /opt/hetslam/healthcheck.py tracker      # router endpoint from HETSLAM_TRACKER_CONNECT
"""

import os
import socket
import sys


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    service = argv[1]
    from hetslam.services.health import query_health
    from hetslam.transport.session import open_session

    connect = os.environ.get(f"HETSLAM_{service.upper()}_CONNECT", "tcp/127.0.0.1:7447").split(",")
    host = socket.gethostname()
    # in a secure deployment (HETSLAM_SECRETS set) it joins as the service's own role
    session = open_session("client", connect, connect_timeout_s=3.0, role=service)
    try:
        # the default service id is <service>-<host>-<pid>: ours carries this container's host name
        mine = [h for h in query_health(session, service, timeout_s=3.0) if host in str(h.get("id", ""))]
    finally:
        session.close()
    if not mine:
        print(f"{service} on {host}: no health reply")
        return 1
    print(f"{service} {mine[0].get('id')}: {mine[0].get('state', 'answering')}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
