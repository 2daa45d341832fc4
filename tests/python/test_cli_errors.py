#!/usr/bin/python3
"""The runner refuses bad parameter files the way a user needs it to.

For each bad run file, `rubble-sim shear` (and `pack` for some) must
  * exit with status 2,
  * say on stderr "rubble-sim: invalid_input: ..." with the offending key and value, and
  * leave nothing behind: no OUT.h5, no OUT*.tmp, no .xdmf (a half-written result that looks
    like a result is worse than none), and an existing OUT.h5 untouched.
Also: `rubble-sim presets` lists the presets, `--help` works, an unknown --preset and an
unreadable run file are refused.

Prints each check; exits 0 when all pass (tests/harness.py: -k TEST runs some of the tests).
    /usr/bin/python3 tests/python/test_cli_errors.py --sim build/rubble-sim
"""
import os
import re
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import harness  # noqa: E402  (tests/harness.py)

SIM = None  # the rubble-sim executable (--sim)
TIMEOUT = 120  # s; a refused file must fail before any simulation starts, so this is generous

# (name, run file text, subcommands to try, substrings stderr must contain)
BAD_FILES = [
    ("negative pressure", "[loading]\npressure = -5\n", ["shear"],
     ["loading.pressure", "-5", "Pa"]),
    ("nan pressure", "[loading]\npressure = nan\n", ["shear"],
     ["loading.pressure", "nan"]),
    ("unknown key", "[loading]\npresure = 5000\n", ["shear"],
     ["loading.presure", "pressure"]),
    ("unknown table", "[lodaing]\npressure = 5000\n", ["shear"],
     ["lodaing"]),
    ("box shorter than a block", "[box]\nlength = 0.05\n[particles]\nsize = \"large\"\n",
     ["pack", "shear"], ["box.length", "0.05"]),
    ("porosity 1.0", "[packing]\nporosity = 1.0\n", ["pack", "shear"],
     ["packing.porosity", "1"]),
    ("porosity 1.5", "[packing]\nporosity = 1.5\n", ["shear"],
     ["packing.porosity", "1.5"]),
    ("string for a number", "[loading]\npressure = \"high\"\n", ["shear"],
     ["loading.pressure", "high"]),
    ("float for an integer", "[packing]\nseed = 2.5\n", ["pack"],
     ["packing.seed", "2.5"]),
    ("negative cohesion", "[breakage]\ncohesion = -1\n", ["shear"],
     ["breakage.cohesion", "-1"]),
    ("width with a size class", "[particles]\nsize = \"small\"\nwidth = 0.05\n", ["shear"],
     ["particles.width", "0.05"]),
    ("unknown preset in the file", "[fidelity]\npreset = \"turbo\"\n", ["shear"],
     ["fidelity.preset", "turbo"]),
    ("syntax error", "[loading\npressure = 1\n", ["shear"],
     ["line 1"]),
]

PRESETS = ["paper", "fast", "draft", "smoke"]
ERROR_PREFIX = re.compile(r"rubble-sim: invalid[_ ]input: ")


class Checks:
    def __init__(self):
        self.failures = []

    def check(self, condition, what, detail=""):
        print(f"  {'ok  ' if condition else 'FAIL'} {what}")
        if not condition:
            if detail:
                print("       " + detail.strip().replace("\n", "\n       "))
            self.failures.append(what)
        return condition

    def all_passed(self):
        """Fails the test when a check failed (after every check has been printed)."""
        assert not self.failures, f"{len(self.failures)} check(s) failed: " + "; ".join(self.failures)


def run(cmd):
    return subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT)


def leftovers(directory, keep):
    """Files in `directory` other than those named in `keep`."""
    return sorted(set(os.listdir(directory)) - set(keep))


def check_refused(checks, sim, workdir, name, text, sub, expected, extra_args=()):
    """A refused run file: status 2, a message naming key and value, and no output."""
    case = tempfile.mkdtemp(prefix=re.sub(r"\W+", "_", f"{sub}_{name}_"), dir=workdir)
    run_file = os.path.join(case, "run.toml")
    with open(run_file, "w") as f:
        f.write(text)
    out = os.path.join(case, "OUT.h5")
    print(f"{sub}: {name}")
    r = run([sim, sub, run_file, "-o", out, *extra_args])
    detail = f"status {r.returncode}\nstderr: {r.stderr}"
    checks.check(r.returncode == 2, "exit status 2", detail)
    checks.check(ERROR_PREFIX.search(r.stderr) is not None,
                 "stderr says 'rubble-sim: invalid_input: ...'", detail)
    for s in expected:
        checks.check(s in r.stderr, f"stderr names {s!r}", detail)
    left = leftovers(case, ["run.toml"])
    checks.check(not left, "no output file (OUT.h5, OUT*.tmp, .xdmf) left behind", f"found {left}")


def check_existing_output_untouched(checks, sim, workdir):
    """A refused run must not clobber a result already at the output path."""
    case = tempfile.mkdtemp(prefix="existing_", dir=workdir)
    run_file = os.path.join(case, "run.toml")
    with open(run_file, "w") as f:
        f.write("[loading]\npressure = -5\n")
    out = os.path.join(case, "OUT.h5")
    sentinel = b"an earlier result\n"
    with open(out, "wb") as f:
        f.write(sentinel)
    print("shear: refused run over an existing OUT.h5")
    r = run([sim, "shear", run_file, "-o", out])
    checks.check(r.returncode == 2, "exit status 2", f"status {r.returncode}\nstderr: {r.stderr}")
    with open(out, "rb") as f:
        checks.check(f.read() == sentinel, "the existing OUT.h5 is unchanged")
    left = leftovers(case, ["run.toml", "OUT.h5"])
    checks.check(not left, "no temporary or .xdmf file left behind", f"found {left}")


def check_unreadable_file(checks, sim, workdir):
    case = tempfile.mkdtemp(prefix="missing_", dir=workdir)
    missing = os.path.join(case, "no_such_run.toml")
    out = os.path.join(case, "OUT.h5")
    print("shear: run file that does not exist")
    r = run([sim, "shear", missing, "-o", out])
    detail = f"status {r.returncode}\nstderr: {r.stderr}"
    checks.check(r.returncode != 0, "non-zero exit status", detail)
    checks.check("no_such_run.toml" in r.stderr, "stderr names the path", detail)
    checks.check(not leftovers(case, []), "no output file left behind", f"found {leftovers(case, [])}")


def check_presets_and_help(checks, sim):
    print("presets")
    r = run([sim, "presets"])
    detail = f"status {r.returncode}\nstdout: {r.stdout}\nstderr: {r.stderr}"
    checks.check(r.returncode == 0, "`rubble-sim presets` exits 0", detail)
    for name in PRESETS:
        checks.check(re.search(rf"\b{name}\b", r.stdout) is not None, f"lists preset {name!r}", detail)

    print("--help")
    r = run([sim, "--help"])
    detail = f"status {r.returncode}\nstdout: {r.stdout}\nstderr: {r.stderr}"
    checks.check(r.returncode == 0, "`rubble-sim --help` exits 0", detail)
    for sub in ["pack", "shear", "summary", "presets"]:
        checks.check(sub in r.stdout, f"usage mentions {sub!r}", detail)


def test_presets_and_help(tmp):
    checks = Checks()
    check_presets_and_help(checks, SIM)
    checks.all_passed()


def test_bad_files_refused(tmp):
    checks = Checks()
    for name, text, subs, expected in BAD_FILES:
        for sub in subs:
            check_refused(checks, SIM, tmp, name, text, sub, expected)
    # The command line's --preset is checked like the file's [fidelity] preset.
    check_refused(checks, SIM, tmp, "unknown --preset", "", "shear", ["turbo"], extra_args=["--preset", "turbo"])
    checks.all_passed()


def test_existing_output_untouched(tmp):
    checks = Checks()
    check_existing_output_untouched(checks, SIM, tmp)
    checks.all_passed()


def test_unreadable_file(tmp):
    checks = Checks()
    check_unreadable_file(checks, SIM, tmp)
    checks.all_passed()


def flags(p):
    p.add_argument("--sim", required=True, help="path to the rubble-sim executable")


def setup(args):
    global SIM
    SIM = os.path.abspath(args.sim)
    if not os.access(SIM, os.X_OK):
        sys.exit(f"rubble-sim not found or not executable: {SIM}")


if __name__ == "__main__":
    harness.main(flags, setup=setup)
