"""Who may do what on the bus of a secure topology: the router's Zenoh access control, one policy
per role, deny by default (docs/protocol.md, "Roles on the bus").

Every process joins the router as a client over mutual TLS with its role's certificate
(transport/certificates.py); the router knows the role from the certificate's common name and
filters each message at its ingress (what a client sends) and egress (what it is sent). Scouting
is off everywhere, so no two clients link directly past the router.

ROLE_RIGHTS is the table: for each role, the verbs it may use on which key expressions.
    publish   put samples                    (ingress put; egress declare_subscriber, so that a
                                               publisher learns its subscribers and sends at all)
    subscribe receive samples                (ingress declare_subscriber; egress put)
    serve     declare a queryable, reply     (ingress declare_queryable and reply)
    queried   be sent queries                (egress query; the query's own key expression is
                                               checked, e.g. hetslam/health/*/*, so this is wider
                                               than what the role serves)
    ask       query                          (ingress query; egress reply and declare_queryable)
    token     hold a liveliness token        (ingress liveliness_token)
    watch     see liveliness tokens          (ingress declare_liveliness_subscriber and
                                               liveliness_query; egress liveliness_token and reply)
Anything not in the table is refused: a forged ResetMap from a feeder, a pose from a worker, a
worker token from the API, a frame from a tracker.
"""

from __future__ import annotations

from hetslam.transport import keys

_R = keys.ROOT
RUN = f"{_R}/run/*"
ROS2 = f"{_R}/*"  # hetslam/<run-token>/<stream>: the ROS 2 messages for zenoh-bridge-ros2dds (docs/ros.md)

ROLE_RIGHTS: dict[str, dict[str, tuple[str, ...]]] = {
    "feeder": {
        "publish": (f"{RUN}/frames",),
        "subscribe": (f"{RUN}/poses",),
        "ask": (f"{_R}/health/**",),
    },
    "tracker": {
        "publish": (f"{RUN}/keyframes", f"{RUN}/poses", f"{RUN}/status", f"{ROS2}/pose", f"{ROS2}/tf", f"{ROS2}/path"),
        "subscribe": (f"{RUN}/frames", f"{RUN}/map"),
        "serve": (f"{_R}/health/tracker/*",),
        "queried": (f"{_R}/health/**",),
        # snapshot: a restarted tracker resumes a run from the mapper's map
        "ask": (f"{_R}/accel/jobs/**", f"{_R}/accel/caps/*", f"{_R}/health/**", f"{RUN}/snapshot"),
        "watch": (keys.WORKER_TOKENS,),
    },
    "mapper": {
        "publish": (f"{RUN}/map", f"{ROS2}/map_points"),
        "subscribe": (f"{RUN}/keyframes", f"{RUN}/poses", f"{RUN}/status"),
        "serve": (f"{_R}/health/mapper/*", f"{RUN}/snapshot"),
        "queried": (f"{_R}/health/**", f"{RUN}/snapshot"),
        "ask": (f"{_R}/health/**",),
    },
    "worker": {
        "serve": (f"{_R}/accel/jobs/**", f"{_R}/accel/caps/*"),
        "queried": (f"{_R}/accel/jobs/**", f"{_R}/accel/caps/*"),
        "token": (keys.WORKER_TOKENS,),
        "ask": (f"{_R}/accel/caps/*",),  # `accel_worker --check-health` asks its own capabilities
    },
    "api": {
        "subscribe": (f"{_R}/run/**",),
        "ask": (f"{_R}/accel/caps/*", f"{_R}/health/**"),
        "watch": (keys.WORKER_TOKENS,),
    },
    "viewer": {
        "subscribe": (f"{_R}/run/**",),
        "ask": (f"{_R}/accel/caps/*", f"{_R}/health/**"),
        "watch": (keys.WORKER_TOKENS,),
    },
    # `hetslam up`'s own process: waits for the services, answers its restart counters
    "supervisor": {
        "serve": (f"{_R}/health/supervisor/*",),
        "queried": (f"{_R}/health/**",),
        "ask": (f"{_R}/accel/caps/*", f"{_R}/health/**"),
        "watch": (keys.WORKER_TOKENS,),
    },
    # the router's certificate only serves its TLS listener: a client showing it gets no rights
    "router": {},
}

# verb -> ((flow, message), ...) at the router
VERB_MESSAGES: dict[str, tuple[tuple[str, str], ...]] = {
    "publish": (("ingress", "put"), ("egress", "declare_subscriber")),
    "subscribe": (("ingress", "declare_subscriber"), ("egress", "put")),
    "serve": (("ingress", "declare_queryable"), ("ingress", "reply")),
    "queried": (("egress", "query"),),
    "ask": (("ingress", "query"), ("egress", "reply"), ("egress", "declare_queryable")),
    "token": (("ingress", "liveliness_token"),),
    "watch": (("ingress", "declare_liveliness_subscriber"), ("ingress", "liveliness_query"),
              ("egress", "liveliness_token"), ("egress", "reply")),  # fmt: skip
}


def access_control(rights: dict[str, dict[str, tuple[str, ...]]] = ROLE_RIGHTS, roles=None) -> dict:
    """-> the router's `access_control` config section for `rights`: one subject per role (its
    certificate common name), one rule per (role, flow, message), deny by default."""
    roles = list(rights) if roles is None else list(roles)
    rules, subjects, policies = [], [], []
    for role in roles:
        merged: dict[tuple[str, str], list[str]] = {}
        for verb, exprs in rights[role].items():
            for flow_message in VERB_MESSAGES[verb]:
                merged.setdefault(flow_message, [])
                merged[flow_message] += [e for e in exprs if e not in merged[flow_message]]
        if not merged:
            continue
        ids = []
        for (flow, message), exprs in sorted(merged.items()):
            rid = f"{role}-{flow}-{message}"
            rules.append({"id": rid, "permission": "allow", "flows": [flow], "messages": [message], "key_exprs": exprs})
            ids.append(rid)
        subjects.append({"id": f"role-{role}", "cert_common_names": [role]})
        policies.append({"id": f"policy-{role}", "rules": ids, "subjects": [f"role-{role}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def may(role: str, verb: str, key: str) -> bool:
    """Whether ROLE_RIGHTS lets `role` use `verb` on the concrete key `key` (for docs and tests;
    the router decides with Zenoh's own key-expression matching)."""
    import zenoh

    k = zenoh.KeyExpr(key)
    return any(zenoh.KeyExpr(e).includes(k) for e in ROLE_RIGHTS.get(role, {}).get(verb, ()))
