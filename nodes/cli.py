"""`kust node ROLE ...` (one node) and `kust run ...` (a whole local swarm for the main job)."""

from __future__ import annotations

import sys

from kust.errors import InputError

from .runtime import ROLES, add_node_args, config_from_args, run_node


def register_node(parser):
    """Start one node of a kust swarm (coordinator, screener or recorder) in this process."""
    parser.add_argument("role", choices=sorted(ROLES), help="the node's role")
    add_node_args(parser)
    parser.set_defaults(func=_node)


def _node(args) -> int:
    from . import access

    try:
        doc = access.auth_from_file(args.auth_file) if args.auth_file else None
        if doc is not None and not args.node_id:
            args.node_id = doc["user"]  # the identity the file is for (kust run --remote-workers prints both)
        cfg = config_from_args(args.role, args)
        if doc is not None and doc["run_id"] != cfg.run_id:
            raise ValueError(f"{cfg.auth_file}: expected credentials for run {cfg.run_id!r}, got run {doc['run_id']!r}")
        if doc is not None and (doc["user"] != cfg.node_id or doc["role"] != args.role):
            raise ValueError(f"{cfg.auth_file}: expected credentials for {args.role} {cfg.node_id!r}, "
                             f"got {doc['role']} {doc['user']!r}")
    except ValueError as exc:
        raise InputError(str(exc)) from None
    return run_node(cfg)


def register_certs(parser):
    """Make the TLS certificates of a run spread over machines: a fresh CA (its private key is not kept),
    one certificate and 0600 key per node (common name = node id, which the access-control rules name),
    the coordinator's also valid for --hosts. Copy ca.pem, ID.pem and ID.key to node ID's machine only,
    and start each node with --tls DIR (docs/security.md)."""
    parser.add_argument("dir", metavar="DIR", help="where the files go (made 0700)")
    parser.add_argument("--node", action="append", required=True, metavar="ID=ROLE",
                        help="a node of the run (repeat; exactly one with role coordinator)")
    parser.add_argument("--hosts", nargs="+", default=["localhost", "127.0.0.1"], metavar="HOST",
                        help="DNS names or IP addresses the workers use to reach the coordinator (default: localhost 127.0.0.1)")
    parser.add_argument("--days", type=int, default=30, help="validity in days (default 30)")
    parser.set_defaults(func=_certs)


def _certs(args) -> int:
    from . import access

    nodes = {}
    for item in args.node:
        nid, _, role = item.partition("=")
        if not nid or not role:
            raise InputError(f"--node: expected ID=ROLE, got {item!r}")
        if role not in ROLES:
            raise InputError(f"--node {item}: expected a role among {', '.join(sorted(ROLES))}, got {role!r}")
        if nid in nodes:
            raise InputError(f"--node {item}: node id {nid!r} given twice")
        nodes[nid] = role
    try:
        paths = access.make_certificates(args.dir, nodes, hosts=args.hosts, days=args.days)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    except OSError as exc:
        raise InputError(f"{args.dir}: cannot write: {exc.strerror}") from None
    print(paths["ca"][0])
    for nid, (cert, key) in paths.items():
        if nid != "ca":
            print(f"{cert} {key}")
    return 0


def register_run(parser):
    """Run the main job on a local swarm: the bush (stage one's Lambert screening, then expansion and
    final stages, pruned by the coordinator) and the low-thrust conversion of its best tours, with a
    coordinator, N screeners, expanders and shooters and a recorder as processes on this machine. Writes
    DIR/tours/, DIR/bush.json, DIR/solution/, DIR/summary.json and DIR/run.mcap and prints a summary."""
    parser.add_argument("--profile", default="quick", metavar="quick|full|FILE.toml",
                        help="run profile: 'quick' (default: a reduced stage-one grid, B = 100), 'full' (the full "
                             "stage-one grid, B = 1000), or a TOML file")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="worker processes per role (default: the profile's, else 2)")
    parser.add_argument("--out", default=None, metavar="DIR", help="output directory (default recordings/<run id>)")
    parser.add_argument("--record", default=None, metavar="FILE.mcap", help="where the recording goes (default DIR/run.mcap)")
    parser.add_argument("--run", dest="run_id", default=None, help="run id (default: run-<time>-<random>)")
    parser.add_argument("--quiet", action="store_true", help="no progress, no summary unless the run fails")
    parser.add_argument("--verbose", action="store_true", help="stream the nodes' logs to stderr (they always go to DIR/nodes.log)")
    parser.add_argument("--tours", nargs="+", metavar="TOUR.json", default=None,
                        help="instead of stage one, convert these impulsive tours to low thrust on shooter nodes (one per "
                             "worker) and keep the best validated solution in DIR/solution/")
    parser.add_argument("--until", choices=("stage1", "bush", "solution"), default=None,
                        help="how far to go: stage one only, the whole bush (tours/, bush.json), or the bush and the "
                             "low-thrust conversion of its best tours (solution/); default: the profile's [run] until, else solution")
    parser.add_argument("--resume", metavar="DIR", default=None,
                        help="carry on a bush run stopped before its end: its settings and the stages it closed come from "
                             "DIR/run.mcap, the rest runs (into --out, default DIR-resumed)")
    parser.add_argument("--force", action="store_true",
                        help="replace the results of an earlier run in DIR (by default a run into such a folder refuses)")
    parser.add_argument("--no-auth", dest="auth", action="store_false", default=None,
                        help="no per-run credentials and access control (default: on; docs/security.md)")
    parser.add_argument("--listen", action="append", default=[], metavar="tcp/ADDR:PORT",
                        help="the coordinator listens here as well, for workers on other machines (the local nodes keep "
                             "using 127.0.0.1); prints the command that starts each --remote-workers worker")
    parser.add_argument("--remote-workers", default="", metavar="ROLE=N,...",
                        help="workers that join from other machines, e.g. expander=2,shooter=1: identities remote-<role>-<k>, "
                             "each with a 0600 credentials file in DIR/remote/ the coordinator admits")
    parser.add_argument("--workers-per-role", default="", metavar="ROLE=N,...",
                        help="local workers of a role, overriding --workers (0: none on this machine), e.g. expander=0")
    parser.set_defaults(func=_run)


def role_counts(text: str, flag: str) -> dict:
    """``expander=2,shooter=1`` -> {"expander": 2, "shooter": 1}; InputError naming ``flag`` otherwise."""
    out = {}
    for item in filter(None, (x.strip() for x in text.split(","))):
        role, _, n = item.partition("=")
        if role not in ROLES or role in ("coordinator", "recorder") or not n.strip().isdigit():
            raise InputError(f"{flag}: expected ROLE=N with ROLE screener, expander or shooter and N >= 0, got {item!r}")
        out[role] = int(n)
    return out


def _run(args) -> int:
    from launch_scripts.run_job import run_job

    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers: expected >= 1, got {args.workers}")
    remote = role_counts(args.remote_workers, "--remote-workers")
    if remote and not args.listen:
        raise InputError("--remote-workers: expected --listen tcp/ADDR:PORT too (where the remote workers connect)")
    return run_job(profile=args.profile, workers=args.workers, out=args.out, record=args.record,
                   run_id=args.run_id, quiet=args.quiet, verbose=args.verbose, stream=sys.stdout, tours=args.tours,
                   auth=args.auth, until=args.until, force=args.force, resume=args.resume, listen=tuple(args.listen),
                   remote_workers=remote, workers_per_role=role_counts(args.workers_per_role, "--workers-per-role"))
