"""The one runner of the Python test scripts under tests/, built on the standard unittest.

A test script defines module-level functions `test_*` and ends with

    if __name__ == "__main__":
        harness.main(flags, setup=setup, fixture=fixture)

and harness.main then
  * parses the script's own flags (`flags(parser)` adds them) with parse_known_args; the rest
    of the command line goes to unittest: -k PATTERN (several allowed), -v, -q, -f (failfast)...
  * calls `setup(args)` once (keep the arguments, import the stubs, ...);
  * makes one unittest.TestCase with a method per `test_*` function, in the file's order;
  * gives each test a fresh temporary directory (removed afterwards unless the script's
    `--keep` switch is on, or the test failed and keep_failed is true) and calls the test
    function with the arguments `fixture(function, tmp)` yields (a context manager; without a
    fixture the function is called with the directory alone);
  * prints a line per test (outcome, name, wall time), then unittest's tracebacks and totals,
    and exits 0 when every test passed, 1 when one failed (AssertionError) or had an error (any
    other exception), 5 when -k matched nothing, and `skip_code` (ctest's SKIP_RETURN_CODE, 77)
    when a test was skipped (it raised unittest.SkipTest) and none failed.
"""
import argparse
import contextlib
import os
import shutil
import sys
import tempfile
import time
import types
import unittest

__unittest = True  # unittest leaves the frames of this module out of the tracebacks it prints
NO_TESTS = 5  # the exit status when no test was selected (as unittest does from Python 3.12 on)


def wait_for(predicate, timeout, what, interval=0.1, deadline=None):
    """The one bounded polling loop of the tests: calls predicate() every `interval` s until it
    returns a true value, which is returned; after `timeout` s (or at the monotonic `deadline`,
    when that comes first) an AssertionError naming `what`."""
    end = time.monotonic() + timeout
    if deadline is not None:
        end = min(end, deadline)
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


@contextlib.contextmanager
def temp_dir(prefix, keep=False, keep_failed=False):
    """A new temporary directory, removed at the end unless `keep` (or `keep_failed` and the
    body raised); says where it is when it stays."""
    path = tempfile.mkdtemp(prefix=prefix)
    failed = False
    try:
        yield path
    except unittest.SkipTest:
        raise
    except BaseException:
        failed = True
        raise
    finally:
        if keep or (failed and keep_failed):
            print(f"      files kept in {path}", flush=True)
        else:
            shutil.rmtree(path, ignore_errors=True)


class _Result(unittest.TextTestResult):
    """At verbosity 2 and more, one line after each test: its outcome, its name and how long it
    took (instead of unittest's "name ... ok", which the test's own output would cut in two)."""

    def __init__(self, stream, descriptions, verbosity):
        super().__init__(stream, descriptions, verbosity)
        self.lines, self.showAll = self.showAll, False

    def startTest(self, test):
        self.outcome, self.started = "ok", time.monotonic()
        super().startTest(test)

    def addFailure(self, test, err):
        super().addFailure(test, err)
        self.outcome = "FAIL"

    def addError(self, test, err):
        super().addError(test, err)
        self.outcome = "ERROR"

    def addSkip(self, test, reason):
        super().addSkip(test, reason)
        self.outcome = "SKIP"
        self.reason = reason

    def stopTest(self, test):
        super().stopTest(test)
        if self.lines:
            name = test.id().rsplit(".", 1)[-1]
            line = f"{self.outcome:5} {name} ({time.monotonic() - self.started:.1f} s)"
            self.stream.writeln(line + (f": {self.reason}" if self.outcome == "SKIP" else ""))
            self.stream.flush()


class _Runner(unittest.TextTestRunner):
    """unittest's text runner on stdout (in order with what the tests print), with _Result."""
    resultclass = _Result

    def __init__(self, **kwargs):
        super().__init__(stream=sys.stdout, **kwargs)


def _default_fixture(test, tmp):
    return contextlib.nullcontext((tmp,))


def _method(function, fixture, prefix, keep, keep_failed):
    def run(self):
        with temp_dir(f"{prefix}-{function.__name__}-", keep, keep_failed) as tmp:
            with fixture(function, tmp) as args:
                function(*args)
    run.__name__ = function.__name__
    run.__doc__ = function.__doc__
    return run


def main(flags=None, setup=None, fixture=None, keep_failed=False, skip_code=None):
    """Runs the test_* functions of the script being run (the __main__ module) and exits."""
    script = sys.modules["__main__"]
    parser = argparse.ArgumentParser(
        description=script.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter, allow_abbrev=False,
        epilog="Other arguments go to unittest: -k PATTERN (run the tests whose name contains it; "
               "several -k allowed), -v, -q, -f (stop at the first failure), -b, ...")
    if flags:
        flags(parser)
    args, rest = parser.parse_known_args()
    if setup:
        setup(args)

    functions = [f for name, f in vars(script).items()
                 if name.startswith("test_") and isinstance(f, types.FunctionType) and f.__module__ == "__main__"]
    stem = os.path.splitext(os.path.basename(script.__file__))[0]
    keep = getattr(args, "keep", False) is True  # a --keep switch (store_true) of the script
    methods = {f.__name__: _method(f, fixture or _default_fixture, f"rubble-{stem}", keep, keep_failed)
               for f in functions}
    suite = types.ModuleType("__main__")
    suite.Tests = type("Tests", (unittest.TestCase,), dict(methods, __module__="__main__"))
    order = {name: i for i, name in enumerate(methods)}
    loader = unittest.TestLoader()
    # The file's order, not the alphabetical one (sortTestMethodsUsing = None would leave dir()'s).
    loader.sortTestMethodsUsing = lambda a, b: order[a] - order[b]

    # warnings=False: Python's own warning filters, as before (unittest would turn ResourceWarning on).
    program = unittest.main(module=suite, argv=[sys.argv[0]] + rest, testRunner=_Runner, testLoader=loader,
                            verbosity=2, warnings=False, exit=False)
    result = program.result
    if result.testsRun == 0:
        print("no test selected", flush=True)
        sys.exit(NO_TESTS)
    if not result.wasSuccessful():
        sys.exit(1)
    sys.exit(skip_code if result.skipped and skip_code is not None else 0)


# /meta attributes of a run file that describe the attempt, not the result (docs/hdf5-layout.md).
ATTEMPT_META = frozenset({"wall_time", "host", "started", "particle_steps_per_second", "threads", "resumed_steps",
                          "resumed_from"})


def run_file_differences(a_path, b_path, ignore_meta=ATTEMPT_META):
    """Every dataset and attribute that differs between two HDF5 files, compared as stored (the
    bytes of numbers, so that 0.0 and -0.0 or two NaNs of other payloads differ); /meta's
    attributes named in `ignore_meta` excepted. Needs h5py (Debian's /usr/bin/python3)."""
    import h5py
    import numpy as np
    out = []

    def same(x, y):
        x, y = np.asarray(x), np.asarray(y)
        if x.dtype.kind in "OSU" or y.dtype.kind in "OSU":
            return x.shape == y.shape and bool(np.all(x == y))
        return x.shape == y.shape and x.dtype == y.dtype and x.tobytes() == y.tobytes()

    def attributes(g, h, path, ignore=()):
        for k in sorted(set(g.attrs) | set(h.attrs)):
            if k in ignore:
                continue
            if k not in g.attrs or k not in h.attrs:
                out.append(f"{path}@{k} only in one file")
            elif not same(g.attrs[k], h.attrs[k]):
                out.append(f"{path}@{k}: {g.attrs[k]!r} vs {h.attrs[k]!r}")

    def walk(g, h, path):
        attributes(g, h, path or "/", ignore_meta if path == "/meta" else ())
        for k in sorted(set(g) | set(h)):
            if k not in g or k not in h:
                out.append(f"{path}/{k} only in one file")
            elif isinstance(g[k], h5py.Group):
                walk(g[k], h[k], f"{path}/{k}")
            else:
                if not same(g[k][()], h[k][()]):
                    out.append(f"{path}/{k} differs")
                attributes(g[k], h[k], f"{path}/{k}")

    with h5py.File(a_path, "r") as a, h5py.File(b_path, "r") as b:
        walk(a, b, "")
    return out
