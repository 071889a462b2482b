"""Pydantic models of the ``ninb serve`` API (request options, answers, jobs)."""

from __future__ import annotations

from typing import Any, Dict, List, Literal, Optional

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, WithJsonSchema
from typing_extensions import Annotated

from .._checks import SEED_MAX, check_seed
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


#: a seed, checked by the rule the API and the CLI use (ninb._checks.check_seed)
Seed = Annotated[Optional[Annotated[int, Field(ge=0, le=SEED_MAX)]], BeforeValidator(check_seed)]


class Options(BaseModel):
    """Sampling options; caps (samples, steps, frames) are the server's limits in ``/v1/model``.

    Strict: a value of another JSON type is refused, never converted (``"4"`` is not 4, ``true``
    is not 1, ``"yes"`` is not true), as :class:`ninb.InBetweener` refuses it."""

    model_config = ConfigDict(extra="forbid", strict=True)

    length: Optional[int] = Field(None, ge=1, le=2**31 - 1, description="output frames at the keys' fps (default: last key + 1)")
    n_samples: int = Field(1, ge=1, le=2**31 - 1, description="motions to sample")
    method: Method = Field("img", description="sampling / guidance method")
    steps: Optional[int] = Field(None, ge=1, le=2**31 - 1, description="sampler steps (default: the server's default_steps)")
    cfg: Optional[float] = Field(None, ge=-100.0, le=100.0, allow_inf_nan=False,
                                 description="classifier-free guidance scale (default: the model's for the method, /v1/model)")
    seed: Seed = Field(None, description="same seed, same motions; an integer in [0, 2**64)")
    exact: bool = Field(False, description="post-process: make constrained joints hit their keys")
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
