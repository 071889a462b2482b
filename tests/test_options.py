"""One schema for a call's options (ninb.options): ``InBetweener.inbetween``, the ``ninb inbetween``
flags and the service's request model take their options, defaults and bounds from it, and refuse
the same value in the same words."""

from __future__ import annotations


import pytest

from model_fixtures import WALK, serving, walk_motion

import ninb
from ninb._checks import MAX_ROWS, SEED_MAX
from ninb.errors import NinbValueError
from ninb.options import OutputOptions, SampleOptions, specs

#: (option, CLI flag, a value every surface refuses, words of the refusal)
BAD = [
    ("cfg", "--cfg", 100.5, "in [0.0, 100.0]"),
    ("cfg", "--cfg", -0.5, "in [0.0, 100.0]"),
    ("seed", "--seed", SEED_MAX + 1, "[0, 18446744073709551615]"),
    ("n_samples", "--samples", 0, "[1, 4096]"),
    ("n_samples", "--samples", MAX_ROWS + 1, "[1, 4096]"),
    ("steps", "--steps", 0, "in [1,"),
    ("method", "--method", "IMG", "one of"),
]


def _api(pipe, name, value):
    keys = ninb.Keyframes.from_motion(walk_motion(), [0, 20])
    pipe.inbetween(keys, length=21, rig=None, **{"method": "slerp", name: value})


@pytest.mark.parametrize("name, flag, value, words", BAD)
def test_the_api_refuses_naming_the_option(tiny_pipe, name, flag, value, words):
    with pytest.raises(NinbValueError, match=rf"^{name}: .*{words.replace('[', '.').replace(']', '.')}"):
        _api(tiny_pipe, name, value)


@pytest.mark.parametrize("name, flag, value, words", BAD)
def test_the_cli_refuses_in_the_same_words(tiny_model_dir, tmp_path, capsys, name, flag, value, words):
    from ninb.cli import main

    code = main(["inbetween", str(WALK), "--scale", "0.01", "--frames", "0,20", "--model", str(tiny_model_dir),
                 "--out", str(tmp_path / "o"), flag, str(value), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and words in err and flag in err, err
    assert not (tmp_path / "o").exists()


@pytest.fixture(scope="module")
def client(tiny_pipe, tiny_model_dir):
    pytest.importorskip("httpx", reason="fastapi's TestClient needs httpx")
    from ninb.serve import ServeConfig, create_app

    app = create_app(ServeConfig(model=str(tiny_model_dir), max_samples=MAX_ROWS, max_batch_rows=MAX_ROWS,
                                 max_steps=1000), pipe=tiny_pipe)
    with serving(app) as c:
        yield c


@pytest.mark.parametrize("name, flag, value, words", BAD)
def test_the_service_refuses_naming_the_field(client, name, flag, value, words):
    keys = ninb.Keyframes.from_motion(walk_motion(), [0, 20])
    r = client.post("/v1/inbetween", json={"keyframes": keys.to_dict(), "method": "slerp", name: value})
    assert r.status_code == 422 and r.json()["field"] == name, r.text


def test_the_flags_and_the_request_model_are_the_schema():
    """Every option of the schema is a flag of ``ninb inbetween`` and a field of the service's
    request, with the schema's default and bounds."""
    from ninb.cli import build_parser

    ib = build_parser("inbetween")._subparsers._group_actions[0].choices["inbetween"]
    dests = {a.dest: a for a in ib._actions}
    pytest.importorskip("fastapi")
    from ninb.serve.schemas import Options

    schema = Options.model_json_schema()["properties"]
    for cls in (SampleOptions, OutputOptions):
        for s in specs(cls):
            assert s.name in dests, s.name
            assert s.name in Options.model_fields and Options.model_fields[s.name].default == s.default, s.name
            prop = schema[s.name]
            if s.hi is not None:
                assert str(s.hi) in str(prop) or f"{s.hi:g}" in str(prop), (s.name, prop)
