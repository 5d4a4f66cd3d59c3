"""The commands in README.md and docs/ros.md work as a user types them in bash.

Every line of a ```bash block that starts one of our executables is given to bash itself (word
splitting, quoting, tilde and glob expansion: an unquoted ``~/input/x:=...`` would become the home
directory), with the executable replaced by a function that only prints its arguments. Then:
the options parse (argparse for the tools, rclpy's own argument parser for the nodes), and every
``-r`` remap of decider / safety_gate / sumo_bridge resolves the node's private topic to the
documented target in a real rclpy node (nothing is started or spun).
"""
from __future__ import annotations

import re
import shlex
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DOCS = ("README.md", "docs/ros.md")
NODES = {"decider": "scene_decider.nodes.decider", "safety_gate": "scene_decider.nodes.safety_gate",
         "sumo_bridge": "sumo_bridge.node"}
TOOLS = ("bag_record", "bag_replay", "closed_loop")


def bash_commands(doc: str) -> list[tuple[str, list[str]]]:
    """(source line, argv as bash would pass it) of each command of ours in the doc's bash blocks."""
    text = (REPO / doc).read_text()
    out = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        joined = block.replace("\\\n", " ")
        for line in joined.splitlines():
            words = line.split()
            if not words:
                continue
            exe = Path(words[0]).name
            if exe not in NODES and exe not in TOOLS:
                continue
            lexer = shlex.shlex(line, posix=True, punctuation_chars=True)
            lexer.commenters = "#"
            tokens = list(lexer)  # raises on unbalanced quotes
            assert not any(t in ("&&", "||", ";", "|", "&") for t in tokens), f"{doc}: one command per line: {line}"
            script = 'argv() { printf "%s\\0" "$@"; }; argv ' + line.split(None, 1)[1] if len(words) > 1 else "true"
            res = subprocess.run(["bash", "-c", script], capture_output=True, text=True, cwd=REPO, timeout=30,
                                 env={"HOME": "/home/doc-user", "PATH": "/usr/bin:/bin"})
            assert res.returncode == 0, f"{doc}: bash refused {line!r}: {res.stderr}"
            out.append((line.strip(), [exe, *[a for a in res.stdout.split("\0") if a != ""]]))
    return out


COMMANDS = [(doc, line, argv) for doc in DOCS for line, argv in bash_commands(doc)]


def test_the_docs_show_remapped_nodes_and_every_tool():
    exes = {argv[0] for _, _, argv in COMMANDS}
    assert {"decider", "safety_gate", "bag_record", "bag_replay", "closed_loop"} <= exes, exes
    assert any("-r" in argv for _, _, argv in COMMANDS if argv[0] == "decider")


@pytest.mark.parametrize("doc,line,argv", COMMANDS, ids=[f"{d}:{i}" for i, (d, _, _) in enumerate(COMMANDS)])
def test_a_documented_command_parses_as_typed_in_bash(doc, line, argv, ros_domain):
    assert not any("/home/doc-user" in a for a in argv), f"{doc}: bash expanded a '~' in {line!r}: {argv}"
    if argv[0] in TOOLS:
        import importlib

        from scene_decider.nodes.common import own_args

        mod = importlib.import_module(f"scene_decider.nodes.{argv[0]}")
        mod.parse_args(own_args(argv))  # argparse exits 2 on a bad option (what main() parses)
        return
    import importlib

    import rclpy

    remaps = [argv[i + 1] for i, a in enumerate(argv) if a == "-r"]
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=argv, domain_id=ros_domain)
    try:
        node = rclpy.create_node(argv[0], context=ctx, start_parameter_services=False)
        try:
            for r in remaps:
                src, dst = r.split(":=", 1)
                src = src.split(":", 1)[1] if src.startswith(f"{argv[0]}:") else src
                assert node.resolve_topic_name(src) == dst, f"{doc}: {r!r} does not remap {src} on {argv[0]}"
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    importlib.import_module(NODES[argv[0]])  # the module the executable runs


def test_an_unquoted_private_remap_would_be_caught():
    """The premise of the check above: bash rewrites an unquoted ~/input/... remap to a home path."""
    line = "decider --ros-args -r ~/input/ego:=/x"
    res = subprocess.run(["bash", "-c", 'argv() { printf "%s\\0" "$@"; }; argv ' + line.split(None, 1)[1]],
                         capture_output=True, text=True, env={"HOME": "/home/doc-user", "PATH": "/usr/bin:/bin"})
    assert "/home/doc-user/input/ego:=/x" in res.stdout.split("\0")
