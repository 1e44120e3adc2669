"""The access-control list of a HANES router: who may put, serve and announce what.

One identity per process (``agent-<id>``, ``host-<name>`` for a process hosting several
agents, ``recorder``, ``launcher``) and what the router lets it do, for a run or any run
(``S``: a run id, or ``*``):

====================  =========================================================================
``agent-<id>``        put/reply on ``hanes/S/agent/<id>/**`` and ``hanes/S/host/<id>/**``;
                      queryable ``hanes/S/host/<id>/held``; token ``hanes/S/alive/<id>``;
                      its advanced publishers' ``<key>/@adv/pub/**`` tokens and cache queryables
``host-<NAME>``       the union of its agents' rights
``recorder``          token ``hanes/S/alive/recorder``; nothing to put, reply or serve
``launcher``          put on ``hanes/S/control/**``; token ``hanes/S/alive/launcher``; its
                      cached ``hanes/S/control/outage`` publisher's ``@adv/pub/**`` token
                      and queryable
every identity        subscribe, query, liveliness-subscribe and -query on ``hanes/S/**``,
                      ``hanes/S/*/*/*/@adv/**`` and ``hanes/S/control/*/@adv/**``; its
                      advanced subscribers' tokens ``<key>/@adv/sub/**``; receive (egress)
                      every declaration, query and token there, and every datum (put,
                      delete, reply) -- but an agent process under least privilege
                      (``links``: ``hanes run``'s embedded router) receives the data of
                      :func:`data_keys` only: its own keys, hellos, control, liveliness,
                      Nash rounds, and the step messages, pace and held values of its
                      neighbours' processes
``router``            everything on ``hanes/**`` (router-to-router links)
====================  =========================================================================

An identity is told by its certificate's Common Name (``deploy/``: mutual TLS) or by its
user name (the embedded router of ``hanes run``: per-process passwords, :mod:`hanes_bus.auth`).
Everything else is denied, so a process cannot speak on another's keys at all: the router
drops it before any receiver spends time on it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

ALL_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
]
READ = ["declare_subscriber", "query", "liveliness_query", "declare_liveliness_subscriber"]


def scoped(s: str) -> dict[str, list[str]]:
    """The key expressions of one scope ``s`` (a run id or ``*``)."""
    ns = f"hanes/{s}"
    # '@adv' is a verbatim chunk: no wildcard matches it, so the advanced pub/sub keys
    # (<key>/@adv/pub/<zid>/<eid>/..., <key>/@adv/sub/...) are listed on their own; a
    # process's key is kind/id/topic under the run (three '*'), a control key control/name.
    return {"ns": [f"{ns}/**", f"{ns}/*/*/*/@adv/**", f"{ns}/control/*/@adv/**"]}


def agent_rules(s: str, sfx: str, a: str) -> list[dict]:
    ns = f"hanes/{s}"
    own = [f"{ns}/agent/{a}/**", f"{ns}/host/{a}/**"]
    adv = [f"{ns}/agent/{a}/*/@adv/pub/**", f"{ns}/host/{a}/*/@adv/pub/**"]
    return [
        rule(f"agent-{a}{sfx}-write", ["put", "reply"], own),
        rule(f"agent-{a}{sfx}-serve", ["declare_queryable"], [f"{ns}/host/{a}/held", *adv]),
        rule(f"agent-{a}{sfx}-token", ["liveliness_token"], [f"{ns}/alive/{a}", *adv]),
    ]


def rule(rid: str, messages: list[str], keys: list[str], flows: tuple[str, ...] = ("ingress",)) -> dict:
    return {"id": rid, "messages": messages, "flows": list(flows), "permission": "allow", "key_exprs": keys}


DATA = ["put", "delete", "reply"]  # what the router delivers that carries data
SIGNALS = [m for m in ALL_MESSAGES if m not in DATA]  # declarations, queries, tokens


def data_keys(ns: str, process: str, links: Mapping[str, Sequence[str]]) -> list[str]:
    """The keys whose data the router delivers to process ``process`` under least privilege:
    its own, every agent's hello, the control keys, liveliness (the replies of a liveliness
    query are data), every process's Nash rounds (the distributed iteration stops on the
    largest change of all), the step messages of the processes it hears (``links["in"]``),
    the pace of those that hear it (``links["out"]``), and the held values of both."""
    heard, hearing = list(links.get("in", ())), list(links.get("out", ()))
    keys = [f"{ns}/agent/{process}/**", f"{ns}/host/{process}/**", f"{ns}/agent/*/hello", f"{ns}/control/**"]
    keys += [f"{ns}/control/*/@adv/**", f"{ns}/alive/**", f"{ns}/host/*/nash"]
    keys += [f"{ns}/host/{p}/step" for p in heard] + [f"{ns}/host/{p}/pace" for p in hearing]
    keys += [f"{ns}/host/{p}/held" for p in dict.fromkeys(heard + hearing)]
    return keys


def _receives(
    rules: list[dict],
    common: list[str],
    cn: str,
    process: str,
    ns: str,
    sfx: str,
    links: Mapping[str, Mapping[str, Sequence[str]]] | None,
) -> list[str]:
    """Identity ``cn``'s rules for what the router delivers to its process: ``common``
    (everything of the run) without ``links``, else the signals and the data of
    :func:`data_keys` (its data rule appended to ``rules``)."""
    if links is None:
        return common
    rules.append(rule(f"data-{cn}{sfx}", DATA, data_keys(ns, process, links.get(process, {})), ("egress",)))
    return [f"read{sfx}", f"signals{sfx}", f"subscriber-token{sfx}", f"data-{cn}{sfx}"]


def access_control(
    agents: list[str],
    runs: list[str],
    groups: dict[str, list[str]],
    by: str = "cert_common_names",
    links: Mapping[str, Mapping[str, Sequence[str]]] | None = None,
) -> dict:
    """Zenoh's ``access_control`` section; ``by``: how identities are told (``cert_common_names``
    or ``usernames``), ``groups``: host name -> the agents of that process (its first one, in
    the scenario's order, names its keys).  ``links``: process (by that first agent's id)
    -> ``{"in": processes it hears, "out": processes that hear it}``; with it, an agent
    process receives only the data :func:`data_keys` lists (least privilege), without it
    everything of the run (the recorder and the launcher always do)."""
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []

    def identity(cn: str, rule_ids: list[str]) -> None:
        subjects.append({"id": cn, by: [cn]})
        policies.append({"id": cn, "rules": rule_ids, "subjects": [cn]})

    for s in runs or ["*"]:
        sfx = f"@{s}" if runs else ""
        ns = f"hanes/{s}"
        keys = scoped(s)["ns"]
        rules.append(rule(f"read{sfx}", READ, keys))
        rules.append(rule(f"deliver{sfx}", ALL_MESSAGES, keys, flows=("egress",)))
        # an advanced subscriber (recorder; launcher for results) announces itself with a token
        rules.append(
            rule(
                f"subscriber-token{sfx}",
                ["liveliness_token"],
                [f"{ns}/*/*/*/@adv/sub/**", f"{ns}/control/*/@adv/sub/**"],
            )
        )
        common = [f"read{sfx}", f"deliver{sfx}", f"subscriber-token{sfx}"]
        if links is not None:
            rules.append(rule(f"signals{sfx}", SIGNALS, keys, flows=("egress",)))

        for a in agents:
            rules += agent_rules(s, sfx, a)
        for a in agents:
            identity(
                f"agent-{a}{sfx}",
                _receives(rules, common, f"agent-{a}", a, ns, sfx, links)
                + [f"agent-{a}{sfx}-{w}" for w in ("write", "serve", "token")],
            )
        for name, ids in groups.items():
            identity(
                f"host-{name}{sfx}",
                _receives(rules, common, f"host-{name}", ids[0], ns, sfx, links)
                + [f"agent-{a}{sfx}-{w}" for a in ids for w in ("write", "serve", "token")],
            )
        rules.append(rule(f"recorder{sfx}-token", ["liveliness_token"], [f"{ns}/alive/recorder"]))
        identity(f"recorder{sfx}", [*common, f"recorder{sfx}-token"])
        rules.append(rule(f"launcher{sfx}-write", ["put"], [f"{ns}/control/**"]))
        outage_adv = [f"{ns}/control/outage/@adv/pub/**"]  # the cached outages (launcher.run)
        rules.append(rule(f"launcher{sfx}-token", ["liveliness_token"], [f"{ns}/alive/launcher", *outage_adv]))
        rules.append(rule(f"launcher{sfx}-serve", ["declare_queryable", "reply"], outage_adv))
        identity(f"launcher{sfx}", [*common, f"launcher{sfx}-write", f"launcher{sfx}-token", f"launcher{sfx}-serve"])
    # other routers (a router's certificate has CN "router"): relay everything of HANES
    rules.append(
        rule(
            "router",
            ALL_MESSAGES,
            ["hanes/**", "hanes/*/*/*/*/@adv/**", "hanes/*/control/*/@adv/**"],
            flows=("ingress", "egress"),
        )
    )
    identity("router", ["router"])
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}
