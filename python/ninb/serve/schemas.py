"""Pydantic models of the ``ninb serve`` API (request options, answers, jobs)."""

from __future__ import annotations

from typing import Any, Dict, List, Literal, Optional

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, WithJsonSchema, create_model
from typing_extensions import Annotated

from ..options import OutputOptions, SampleOptions, check_value, specs
from ..keyframes_json import schema as keyframes_schema

__all__ = ["Options", "InbetweenRequest", "InbetweenAnswer", "JobStatus", "ErrorBody", "keyframes_doc_schema"]


def keyframes_doc_schema() -> Dict[str, Any]:
    """The shipped keyframes schema, without the keys OpenAPI does not take inside a document."""
    s = dict(keyframes_schema())
    s.pop("$schema", None)
    s.pop("$id", None)
    return s


def _field(cls, spec):
    """The request field of option ``spec`` of ``cls``: its type, default and bounds (the bounds in
    the OpenAPI schema too), checked by the schema's own rule (:func:`ninb.options.check_value`),
    so the service refuses what the API refuses, in the same words."""
    base = Literal[spec.choices] if spec.choices else spec.type  # type: ignore[valid-type]
    bounds = {k: v for k, v in (("ge", spec.lo), ("le", spec.hi)) if v is not None and spec.type in (int, float)}
    tp = Annotated[base, Field(**bounds)] if bounds else base
    if spec.optional:
        tp = Optional[tp]

    def check(value: Any) -> Any:
        return value if value is None and spec.optional else check_value(cls, spec.name, value)

    return Annotated[tp, BeforeValidator(check)], Field(spec.default, description=spec.doc)


class _Strict(BaseModel):
    """Strict: a value of another JSON type is refused, never converted (``"4"`` is not 4, ``true``
    is not 1, ``"yes"`` is not true), as :class:`ninb.InBetweener` refuses it."""

    model_config = ConfigDict(extra="forbid", strict=True)

    length: Optional[int] = Field(None, ge=1, le=2**31 - 1, description="output frames at the keys' fps (default: last key + 1)")
    format: Optional[Literal["json", "bvh"]] = Field(None, description="answer as ninb-keyframes documents or BVH text (default: json for JSON keys, bvh for a BVH upload)")


#: the request's sampling options: the fields of ninb.options' SampleOptions and OutputOptions (caps
#: such as max_samples and max_steps are the server's limits in ``/v1/model``)
Options = create_model("Options", __base__=_Strict, __doc__="Sampling options of a request (ninb.options).",
                       **{s.name: _field(cls, s) for cls in (SampleOptions, OutputOptions) for s in specs(cls)})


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
