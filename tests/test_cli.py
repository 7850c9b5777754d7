"""One vocabulary across the command lines: the options that name the same thing are spelt the same, take the
same values and state their defaults (compare.run, compare.study, learned.train, testbed.generate,
testbed.export)."""
from __future__ import annotations

import argparse
import contextlib
import io

import pytest

from compare import run as compare_run
from compare import study as compare_study
from softforce import views
from compare.cell_runner import BACKENDS, cell_threads
from learned import train as learned_train
from testbed import export as testbed_export
from testbed import generate as testbed_generate

PARSERS = {
    "compare.run": compare_run._parser,
    "compare.study": compare_study._parser,
    "learned.train": learned_train._parser,
    "testbed.generate": testbed_generate._parser,
    "testbed.export": testbed_export._parser,
}
#: commands that show progress bars (testbed.export prints one summary and has none)
WITH_PROGRESS = ("compare.run", "compare.study", "learned.train", "testbed.generate")
#: commands whose every option states its default in its help (learned.train's other options belong to the
#: training code; its shared options are checked below)
ALL_DEFAULTS_STATED = ("compare.run", "compare.study", "testbed.generate", "testbed.export")


def _options(name: str) -> dict:
    """{primary option string: argparse action} of a command's parser."""
    return {a.option_strings[0]: a for a in PARSERS[name]()._actions if a.option_strings}


def _help_text(name: str) -> str:
    """What ``python -m NAME --help`` prints (the parser's own --help, exit status 0)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as e:
        PARSERS[name]().parse_args(["--help"])
    assert e.value.code == 0
    return out.getvalue()


@pytest.mark.parametrize("name", sorted(PARSERS))
def test_help_lists_the_shared_options(name):
    text = _help_text(name)
    assert "--seed" in text
    if name in WITH_PROGRESS:
        assert "--no-progress" in text


@pytest.mark.parametrize("name", WITH_PROGRESS)
def test_progress_is_no_progress_everywhere(name):
    opts = _options(name)
    act = opts["--no-progress"]
    assert isinstance(act, argparse._StoreTrueAction) and act.default is False
    assert "--quiet" not in opts            # at most an alias of --no-progress, never an option of its own
    assert PARSERS[name]().parse_args(_required(name) + ["--no-progress"]).__dict__[act.dest] is True


def test_quiet_is_the_older_name_of_no_progress():
    p = testbed_generate._parser()
    assert p.parse_args(["--out", "x", "--quiet"]).no_progress is True
    assert p.parse_args(["--out", "x"]).no_progress is False


@pytest.mark.parametrize("name", sorted(PARSERS))
def test_seed_is_an_integer_defaulting_to_zero(name):
    act = _options(name)["--seed"]
    assert act.default in (0, None)          # None: testbed.generate falls back to the folder's stored seed, else 0
    assert "default 0" in act.help
    assert PARSERS[name]().parse_args(_required(name) + ["--seed", "7"]).seed == 7
    with contextlib.redirect_stderr(io.StringIO()), pytest.raises(SystemExit):
        PARSERS[name]().parse_args(_required(name) + ["--seed", "seven"])


def test_backend_has_one_vocabulary():
    gen, study = _options("testbed.generate")["--backend"], _options("compare.study")["--backend"]
    assert tuple(gen.choices) == tuple(study.choices) == tuple(BACKENDS) == tuple(testbed_generate.BACKENDS)
    assert gen.default == study.default == "process"
    assert "multiprocessing" not in gen.choices


def test_threads_mean_the_whole_run_in_run_and_study():
    r, s = _options("compare.run")["--threads"], _options("compare.study")["--threads"]
    assert r.default == s.default == 2 and r.type is s.type is int
    assert "whole" in r.help and "whole" in s.help
    t = _options("learned.train")["--threads"]
    assert t.type is int and "default" in t.help
    # a study's cells share the threads: 2 threads over 2 parallel cells is 1 each, a serial study gets all
    assert cell_threads(s.default, 2, "process") == 1
    assert cell_threads(s.default, 1, "process") == r.default
    assert cell_threads(s.default, 2, "serial") == r.default
    assert cell_threads(3, 4, "ray") == 1


def test_views_are_the_same_in_run_and_study():
    for opt, values in (("--segmentation", views.SEGMENTATION), ("--depth", views.DEPTH)):
        r, s = _options("compare.run")[opt], _options("compare.study")[opt]
        assert tuple(r.choices) == tuple(s.choices) == tuple(values)
        assert r.default == s.default == "auto"
    train = _options("learned.train")
    for opt, values in (("--segmentation", views.SEGMENTATION), ("--depth", views.DEPTH)):
        if opt in train:                     # learned.train takes the views compare.run feeds, when it has them
            assert tuple(train[opt].choices) == tuple(values) and train[opt].default == "auto"


def test_export_writes_a_depth_encoding_not_a_depth_backend():
    opts = _options("testbed.export")
    assert "--depth" not in opts and "--depth-encoding" in opts
    p = testbed_export._parser()
    for flag in ("--depth-encoding", "--depth"):              # --depth: the older name, the same option
        assert p.parse_args(["--data", "a", "--out", "b", flag, "relative8"]).depth == "relative8"
    assert not set(opts["--depth-encoding"].choices) & set(views.DEPTH)


@pytest.mark.parametrize("name", ALL_DEFAULTS_STATED)
def test_every_option_states_its_default(name):
    missing = [opt for opt, a in _options(name).items()
               if opt != "-h" and not a.required and "default" not in (a.help or "").lower()]
    assert not missing, f"{name}: options whose help does not state the default: {missing}"


def _required(name: str) -> list:
    """Arguments a command needs before any other can be parsed."""
    return {"compare.study": ["seeds"], "learned.train": ["--model", learned_train.MODEL_NAMES[0], "--out", "o"],
            "testbed.generate": ["--out", "o"], "testbed.export": ["--data", "d", "--out", "o"]}.get(name, [])


# --- the views' error messages -----------------------------------------------------------------------------
class _Sample:
    def __init__(self, keys):
        self._keys = keys

    def keys(self):
        return self._keys


@pytest.mark.parametrize("keys,meta,expect", [
    (["rgb", "depth_relative"], {"depth_kind": "relative_inverse"}, "--depth relative"),
    (["rgb", "depth"], {}, "--depth oracle"),
    (["rgb"], {}, "no depth frames of its own"),
])
def test_dpt_without_weights_names_what_the_folder_holds(keys, meta, expect):
    with pytest.raises(ValueError, match="--dpt-weights") as e:
        views.resolve(views.ViewSpec("classical", "dpt"), meta, _Sample(keys))
    assert expect in str(e.value)
    assert "no depth/ frames" not in str(e.value)


def test_auto_dpt_without_weights_says_why_dpt():
    with pytest.raises(ValueError, match="auto chose dpt because the folder has no depth/ frames"):
        views.resolve(views.ViewSpec("classical", "auto"), {"format": "recorded"}, _Sample(["rgb"]))
