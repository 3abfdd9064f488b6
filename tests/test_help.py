"""`--help` of every command of every package answers without importing torch or any other heavy library: a command's
config lives in a torch-free module, and the module that runs it is imported only when it runs (issue 14).

One subprocess (this test's imports must not count) forks once per command, so each command's `--help` starts from
the same light state and pays only for its own imports."""

import json
import subprocess
import sys

HEAVY = ("torch", "transformers", "lerobot", "libero", "robosuite", "datasets")
CLIS = {  # console script -> its module (each has `main(argv)`)
    "deltatok": "deltatok.cli",
    "deltaworld": "deltaworld.cli",
    "deltawam": "deltawam.cli",
    "action-dit": "action_dit.cli",
    "deltawam-envs": "deltawam_envs.cli",
    "robot-piper": "robot_piper.cli",
}
PROBE = """
import contextlib, importlib, io, json, os, sys
import numpy, tyro  # light, shared by every command: loaded once, before the forks
heavy, clis = json.loads(sys.argv[1])
for prog, module in clis.items():
    cli = importlib.import_module(module)
    names = [name.split() for name in getattr(cli, "COMMANDS", {})] or [[]]
    for words in names:
        pid = os.fork()
        if pid == 0:
            shown = io.StringIO()
            with contextlib.redirect_stdout(shown), contextlib.redirect_stderr(shown):
                try:
                    code = cli.main([*words, "--help"])
                except SystemExit as exit_:
                    code = exit_.code
            loaded = [m for m in heavy if m in sys.modules]
            print(json.dumps([prog, " ".join(words), code, loaded, len(shown.getvalue())]), flush=True)
            os._exit(0)
        os.waitpid(pid, 0)
"""


def test_help_of_every_command_imports_no_heavy_library():
    out = subprocess.run([sys.executable, "-c", PROBE, json.dumps([HEAVY, CLIS])], capture_output=True, text=True,
                         timeout=300, check=True).stdout  # fmt: skip
    rows = [json.loads(line) for line in out.splitlines()]
    assert {prog for prog, *_ in rows} == set(CLIS), out
    assert sum(prog == "deltawam" for prog, *_ in rows) > 10  # each command of a COMMANDS table, alone
    for prog, command, code, loaded, shown in rows:
        assert code in (0, None) and shown > 100, f"{prog} {command} --help failed (exit {code})"
        assert not loaded, f"`{prog} {command} --help` imports {loaded}: import them where the command runs"
