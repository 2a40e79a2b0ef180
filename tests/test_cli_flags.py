"""The command line over the config dataclasses: flags made from a config carry its fields'
types, defaults and docstrings, build the config they came from, and every command's
summary line is its class docstring's first paragraph."""

import contextlib
import dataclasses
import io
import typing
from pathlib import Path

import pytest

from kinbi.cli.commands import COMMANDS, command_class, summary
from kinbi.cli.flags import build, field_docs, flags_of, tidy_help
from kinbi.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class Demo:
    """A config as kinbi writes them.

    Attributes:
        task: registered task name.
        episodes: rollouts, seeds ``seed, seed + 1, …``; see
            :func:`~kinbi.learn.evaluate.evaluate`.
        lo, hi: the range [m].
        kind: one of :data:`KINDS`.
    """

    task: str
    episodes: int = 3
    lo: float = 0.0
    hi: float = 1.0
    kind: str = "fm"

    def __post_init__(self):
        if self.lo > self.hi:
            raise ConfigError("lo > hi")


def test_field_docs_read_the_attributes_section_as_plain_text():
    docs = field_docs(Demo)
    assert docs["task"] == "registered task name."
    assert docs["episodes"] == "rollouts, seeds seed, seed + 1, …; see evaluate."
    assert docs["lo"] == docs["hi"] == "lo, hi: the range [m]."
    assert docs["kind"] == "one of KINDS."


def test_flags_carry_the_config_fields_and_build_it():
    flags = flags_of(Demo, rename={"kind": "policy"}, defaults={"episodes": 50},
                     help={"hi": "upper end"}, exclude=("lo",))
    fields = {f.name: f for f in dataclasses.fields(flags)}
    assert list(fields) == ["task", "episodes", "hi", "policy"]
    assert fields["task"].default is dataclasses.MISSING  # required as in the config
    assert fields["episodes"].default == 50 and fields["policy"].default == "fm"
    assert fields["policy"].metadata["help"] == "one of KINDS."
    assert fields["hi"].metadata["help"] == "upper end"
    assert typing.get_type_hints(flags)["episodes"] is int

    @dataclasses.dataclass(frozen=True)
    class Command(flags):
        quiet: bool = False

    command = Command(task="lift", policy="dp", hi=2.0)
    assert build(command, Demo, lo=0.5) == Demo("lift", 50, 0.5, 2.0, "dp")
    with pytest.raises(ConfigError, match="lo > hi"):  # the config validates when built
        build(Command(task="lift", hi=-1.0), Demo)
    with pytest.raises(TypeError, match="no flags of"):
        build(command, dataclasses.make_dataclass("Other", [("x", int)]))


def test_flags_of_refuses_names_the_config_lacks():
    for kwargs in ({"rename": {"tsak": "x"}},
                   {"rename": {"kind": "policy"}, "defaults": {"kind": "dp"}},  # by flag name
                   {"help": {"lo": "x"}, "exclude": ("lo",)}, {"exclude": ("nope",)}):
        with pytest.raises(TypeError, match="no such fields"):
            flags_of(Demo, **kwargs)


def test_commands_over_configs_build_them_from_their_defaults(tmp_path):
    """Parsed with only the required flags, each command gives the config its library
    callers get with the same values, except the defaults the command line sets itself."""
    import tyro

    from kinbi.data.collect import CollectConfig
    from kinbi.learn.evaluate import EvalConfig
    from kinbi.learn.inference import SamplerOptions
    from kinbi.learn.policies.base import PolicyConfig
    from kinbi.learn.train import TrainConfig

    collect = tyro.cli(command_class(("collect",)), args=[
        "--task", "lift", "--episodes", "2", "--out", str(tmp_path / "d.hdf5")])
    assert build(collect, CollectConfig) == CollectConfig("lift", 2, tmp_path / "d.hdf5")
    train = tyro.cli(command_class(("train",)), args=[
        "--dataset", "d.hdf5", "--policy", "actionflow", "--ipa", "points"])
    assert build(train, TrainConfig, out=Path("o"), policy=build(train, PolicyConfig)) == \
        TrainConfig(Path("d.hdf5"), Path("o"), PolicyConfig(kind="actionflow", ipa="points"),
                    device="auto")
    ev = tyro.cli(command_class(("eval",)), args=["--checkpoint", "ck", "--no-native"])
    assert build(ev, EvalConfig, options=build(ev, SamplerOptions)) == EvalConfig(
        Path("ck"), 50, options=SamplerOptions(native=False), device="auto",
        video_size=(640, 480))


def test_every_summary_is_its_class_docstring():
    import inspect

    for words in COMMANDS:
        doc = inspect.cleandoc(command_class(words).__doc__)
        assert summary(words) == " ".join(doc.split("\n\n")[0].split()), words
    assert summary(("experiment",)).endswith("JSON + figure; cached.")  # two lines in source


def test_bench_policy_times_every_variant_the_benchmark_knows():
    from kinbi.bench.policy import POLICIES

    assert command_class(("bench", "policy"))().policies == POLICIES


@dataclasses.dataclass(frozen=True)
class _Ragged:
    width: int = 3
    """how wide the thing is, a sentence that runs on
    over a second, indented source line"""
    given: int = dataclasses.field(default=1, metadata={"help": "kept as it is"})
    """not this"""


def test_tidy_help_puts_each_attribute_docstring_on_one_line():
    import tyro

    tidy_help(_Ragged)
    tidy_help(_Ragged)  # a second call changes nothing
    helps = {f.name: f.metadata.get("help") for f in dataclasses.fields(_Ragged)}
    assert helps == {"width": "how wide the thing is, a sentence that runs on over a second, "
                              "indented source line", "given": "kept as it is"}
    shown = io.StringIO()
    with pytest.raises(SystemExit), contextlib.redirect_stdout(shown):
        tyro.cli(_Ragged, args=["--help"])
    text = " ".join(shown.getvalue().replace("│", " ").split())
    assert "runs on over a second" in text


def test_every_command_flag_with_a_docstring_has_one_line_of_help():
    import docstring_parser

    documented = 0
    for words in COMMANDS:
        command = tidy_help(command_class(words))
        docs = {p.arg_name for cls in command.__mro__ if dataclasses.is_dataclass(cls)
                for p in docstring_parser.parse_from_object(cls).params if p.description}
        for f in dataclasses.fields(command):
            if f.name in docs:
                documented += 1
                text = f.metadata.get("help")
                assert text and "\n" not in text and "  " not in text, (words, f.name, text)
    assert documented > 50  # the commands' own flags, beside those made by flags_of
