"""Exports of a trained model for runtimes without Python (:mod:`ninb.export.onnx_export`)."""

from .onnx_export import DEFAULT_OPSET, OPSETS, export_onnx

__all__ = ["export_onnx", "OPSETS", "DEFAULT_OPSET"]
