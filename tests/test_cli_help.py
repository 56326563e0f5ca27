"""Help strings cannot drift: every default they state is read from the parser, the configuration or a registry."""
from __future__ import annotations

import argparse
import re

import pytest

from amfst_cv.cli import build_parser


def _subcommands(parser: argparse.ArgumentParser):
    """(name, parser) of every subcommand, nested ones included (``model check``)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield name, sub
                for inner, subsub in _subcommands(sub):
                    yield f"{name} {inner}", subsub


def _help_of(parser: argparse.ArgumentParser, flag: str) -> str:
    for action in parser._actions:
        if flag in action.option_strings:
            return " ".join((action.help % vars(action) if "%(" in action.help else action.help).split())
    raise KeyError(flag)


def test_every_stated_default_is_the_parsers_default():
    checked = 0
    for name, sub in _subcommands(build_parser()):
        for action in sub._actions:
            text = action.help or ""
            if "default" not in text or action.default in (None, argparse.SUPPRESS, False, []):
                continue
            shown = " ".join((text % vars(action) if "%(" in text else text).split())
            assert str(action.default) in shown, f"amfst {name} {action.option_strings}: {shown!r}"
            checked += 1
    assert checked >= 10


def test_track_help_reads_the_configuration_and_the_registries():
    from amfst_cv.cli.track_cmd import TRACK_OPTIONS
    from amfst_cv.flow import FLOW_BACKENDS
    from amfst_cv.onnx import SessionConfig
    from amfst_cv.tracking import DEFAULT_K, K_RANGES, TrackerConfig

    track = dict(_subcommands(build_parser()))["track"]
    assert f"(default {TrackerConfig().tau_px:g})" in _help_of(track, "--tau-px")
    assert f"(default {TRACK_OPTIONS['tracker'].default})" in _help_of(track, "--tracker")
    frames = _help_of(track, "--frames")
    for kind, (lo, hi) in K_RANGES.items():
        assert (f"{kind} {lo}..{hi} (default {DEFAULT_K[kind]})" if hi > lo else f"{kind} {lo}") in frames
    flow = _help_of(track, "--flow")
    assert flow.startswith(f"flow backend: {TRACK_OPTIONS['flow'].default} (default)")
    assert all(n in flow for n in FLOW_BACKENDS.names())
    assert f"{TRACK_OPTIONS['segmenter'].default} (default)" in _help_of(track, "--segmenter")
    assert f"{TRACK_OPTIONS['disparity'].default} (default)" in _help_of(track, "--disparity")
    assert f"default {','.join(SessionConfig().providers)}" in _help_of(track, "--providers")


def test_prompts_help_reads_the_prompt_configuration():
    from amfst_cv.segmentation.prompts import PromptConfig

    prompts = dict(_subcommands(build_parser()))["prompts"]
    d = PromptConfig()
    assert f"(default {d.n_positive})" in _help_of(prompts, "--positive")
    assert f"(default {d.n_negative})" in _help_of(prompts, "--negative")
    assert f"(default {d.seed})" in _help_of(prompts, "--seed")


@pytest.fixture
def extra_flow():
    from amfst_cv.flow import FLOW_BACKENDS, PyrLKFlow

    class ExtraFlow(PyrLKFlow):
        """A backend registered after import, as an installed plug-in would be."""

    FLOW_BACKENDS.register("test-extra")(ExtraFlow)
    yield "test-extra"
    FLOW_BACKENDS.unregister("test-extra")


def test_a_registered_backend_shows_in_the_help(extra_flow):
    commands = dict(_subcommands(build_parser()))
    assert re.search(r"\btest-extra\b", _help_of(commands["track"], "--flow"))
    assert re.search(r"\btest-extra\b", _help_of(commands["eval"], "--flow"))
