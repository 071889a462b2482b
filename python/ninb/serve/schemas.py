"""Pydantic models of the ``ninb serve`` API (request options, answers, jobs)."""

from __future__ import annotations

from typing import Any, Dict, List, Literal, Optional

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, WithJsonSchema
from typing_extensions import Annotated

from .._checks import CFG_RANGE, MAX_ROWS, SEED_MAX, check_bool, check_cfg, check_n_samples, check_seed, check_steps
from ..guidance.methods import METHODS
from ..keyframes_json import schema as keyframes_schema

__all__ = ["Options", "InbetweenRequest", "InbetweenAnswer", "JobStatus", "ErrorBody", "keyframes_doc_schema"]


def keyframes_doc_schema() -> Dict[str, Any]:
    """The shipped keyframes schema, without the keys OpenAPI does not take inside a document."""
    s = dict(keyframes_schema())
    s.pop("$schema", None)
    s.pop("$id", None)
    return s


Method = Literal[METHODS]  # type: ignore[valid-type]


# seed, cfg and n_samples are checked by the rules the API and the CLI use (ninb._checks); the
# Field bounds only put the same ranges into the OpenAPI schema
Seed = Annotated[Optional[Annotated[int, Field(ge=0, le=SEED_MAX)]], BeforeValidator(check_seed)]
Cfg = Annotated[Optional[Annotated[float, Field(ge=CFG_RANGE[0], le=CFG_RANGE[1])]],
                BeforeValidator(lambda v: None if v is None else check_cfg(v))]
#: the upper bound is the server's max_steps and the model's schedule (checked with the request)
Steps = Annotated[Optional[Annotated[int, Field(ge=1)]],
                  BeforeValidator(lambda v: None if v is None else check_steps(v, 2**31 - 1))]
NSamples = Annotated[Annotated[int, Field(ge=1, le=MAX_ROWS)], BeforeValidator(check_n_samples)]


class Options(BaseModel):
    """Sampling options; caps (samples, steps, frames) are the server's limits in ``/v1/model``.

    Strict: a value of another JSON type is refused, never converted (``"4"`` is not 4, ``true``
    is not 1, ``"yes"`` is not true), as :class:`ninb.InBetweener` refuses it."""

    model_config = ConfigDict(extra="forbid", strict=True)

    length: Optional[int] = Field(None, ge=1, le=2**31 - 1, description="output frames at the keys' fps (default: last key + 1)")
    n_samples: NSamples = Field(1, description="motions to sample (at most the server's max_samples)")
    method: Method = Field("img", description="sampling / guidance method")
    steps: Steps = Field(None, description="sampler steps (default: the server's default_steps, else the model's default sampler; /v1/model)")
    cfg: Cfg = Field(None, description="classifier-free guidance scale (default: the model's for the method, /v1/model)")
    seed: Seed = Field(None, description="same seed, same motions; an integer in [0, 2**64)")
    exact: Annotated[bool, BeforeValidator(lambda v: check_bool(v, "exact"))] = Field(
        False, description="post-process: make constrained joints hit their keys")
    cleanup: Optional[Literal["feet"]] = Field(None, description="post-process: remove foot sliding")
    format: Optional[Literal["json", "bvh"]] = Field(None, description="answer as ninb-keyframes documents or BVH text (default: json for JSON keys, bvh for a BVH upload)")


KeyframesDoc = Annotated[Dict[str, Any], WithJsonSchema(keyframes_doc_schema())]


class InbetweenRequest(Options):
    """A JSON request: keyframes (schema ninb-keyframes v1) and options."""

    keyframes: KeyframesDoc


class InbetweenAnswer(BaseModel):
    motions: Optional[List[Dict[str, Any]]] = Field(None, description="ninb-keyframes documents keyed at every frame")
    bvh: Optional[List[str]] = Field(None, description="BVH texts, one per sample")
    method: str
    steps: int
    cfg: float = Field(description="the classifier-free guidance scale sampled with")
    seed: Optional[int]
    batched_with: int = Field(description="requests sampled in the same batch, this one included")


class JobStatus(BaseModel):
    id: str
    status: Literal["queued", "running", "done", "failed", "cancelled"]
    progress: float
    result: Optional[InbetweenAnswer] = None
    error: Optional[Dict[str, Any]] = None


class ErrorBody(BaseModel):
    status: int
    field: str
    detail: str
