"""Judge a submitted ONNX graph as data, before any onnxruntime session exists.

A graph is data, not code, only while every operator is one of the standard ONNX set that
onnxruntime implements itself. `check_graph` parses the bytes with onnx's protobuf reader
(external data is never loaded) and refuses, with a `CheckpointError` subclass:

1. a graph above `limits.graph_bytes` (before parsing) or with more than `limits.nodes`
   nodes, subgraphs (If / Loop / Scan bodies) included (`CheckpointTooLarge`);
2. any domain but the standard one ("" / "ai.onnx") in the opset imports or on a node, a
   local function, training info, or an op the standard set at the imported opset does not
   define (`CustomOperator`): such ops would need a custom-op library, and none is ever
   registered;
3. any tensor (initialiser, Constant or other tensor attribute, in any subgraph) whose
   data is external, i.e. names a file to read (`ExternalData`); sparse and string tensors
   (`MalformedCheckpoint`: a world model needs neither, and a string is where a path hides);
4. a tensor above `limits.initializer_bytes` by its declared shape, or all of a graph's
   above `limits.total_initializer_bytes`, judged before its data is converted
   (`CheckpointTooLarge`), data that does not fill the declared shape (`MalformedCheckpoint`),
   a floating tensor with NaN or infinity (`NonFiniteWeights`);
5. declared inputs and outputs that are not exactly the signature config.json implies:
   names, element types, ranks, fixed sizes, and a symbolic batch (and horizon) axis
   (`SignatureMismatch`); then onnx's own checker (`MalformedCheckpoint`).
"""
from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import onnx
from onnx import AttributeProto, GraphProto, ModelProto, TensorProto, numpy_helper

from cw_server.model.checkpoint import CheckpointTooLarge, MalformedCheckpoint, NonFiniteWeights
from cw_server.model.onnx.format import (
    COST,
    DEFAULT_LIMITS,
    ENCODER,
    PREDICTOR,
    ROLLOUT,
    CustomOperator,
    ExternalData,
    OnnxConfig,
    OnnxLimits,
    SignatureMismatch,
)

STANDARD_DOMAINS = ("", "ai.onnx")
MIN_OPSET = 7
NUMERIC_TYPES: dict[int, type | None] = {
    TensorProto.FLOAT: np.float32, TensorProto.DOUBLE: np.float64, TensorProto.FLOAT16: np.float16,
    TensorProto.BFLOAT16: None, TensorProto.INT8: np.int8, TensorProto.UINT8: np.uint8,
    TensorProto.INT16: np.int16, TensorProto.UINT16: np.uint16, TensorProto.INT32: np.int32,
    TensorProto.UINT32: np.uint32, TensorProto.INT64: np.int64, TensorProto.UINT64: np.uint64,
    TensorProto.BOOL: np.bool_}
FLOAT_TYPES = (TensorProto.FLOAT, TensorProto.DOUBLE, TensorProto.FLOAT16, TensorProto.BFLOAT16)
ELEMENT_TYPES = {"float32": TensorProto.FLOAT, "uint8": TensorProto.UINT8}
SYMBOLIC = None  # a dimension that must be symbolic (dim_param)


@dataclass(frozen=True)
class Port:
    """One declared input or output: its name, element type and dims (SYMBOLIC or a size)."""

    name: str
    dtype: str
    dims: tuple[int | None, ...]


def signature(member: str, config: OnnxConfig) -> tuple[tuple[Port, ...], tuple[Port, ...]]:
    """(inputs, outputs) that graph MEMBER must declare for CONFIG."""
    latent = (SYMBOLIC, *config.latent_shape)
    if member == ENCODER:
        inputs = tuple(Port(key, dtype, (SYMBOLIC, *shape)) for key, (shape, dtype) in config.observations.items())
        return inputs, (Port("latent", "float32", latent),)
    if member == PREDICTOR:
        return ((Port("latent", "float32", latent), Port("action", "float32", (SYMBOLIC, config.action_dim))),
                (Port("next_latent", "float32", latent),))
    if member == ROLLOUT:
        return ((Port("latent", "float32", latent),
                 Port("actions", "float32", (SYMBOLIC, SYMBOLIC, config.action_dim))),
                (Port("latents", "float32", (SYMBOLIC, SYMBOLIC, *config.latent_shape)),))
    if member == COST:
        flat = (SYMBOLIC, config.planning_size)
        return ((Port("predicted", "float32", flat), Port("goal", "float32", flat)),
                (Port("cost", "float32", (SYMBOLIC,)),))
    raise ValueError(f"no signature for {member!r}")


def _type_name(data_type: int) -> str:
    return TensorProto.DataType.Name(data_type) if data_type in TensorProto.DataType.values() else str(data_type)


def _graphs(graph: GraphProto) -> Iterator[GraphProto]:
    """GRAPH and every subgraph held in a node attribute, depth first."""
    yield graph
    for node in graph.node:
        for attribute in node.attribute:
            if attribute.type == AttributeProto.GRAPH:
                yield from _graphs(attribute.g)
            elif attribute.type == AttributeProto.GRAPHS:
                for sub in attribute.graphs:
                    yield from _graphs(sub)


def _tensors(graph: GraphProto) -> Iterator[tuple[str, TensorProto]]:
    """(where, tensor) for every tensor stored in GRAPH itself: initialisers and tensor attributes."""
    for tensor in graph.initializer:
        yield f"initialiser {tensor.name!r:.80}", tensor
    for node in graph.node:
        for attribute in node.attribute:
            where = f"{node.op_type} node {node.name!r:.60} attribute {attribute.name!r:.40}"
            if attribute.type == AttributeProto.TENSOR:
                yield where, attribute.t
            elif attribute.type == AttributeProto.TENSORS:
                for tensor in attribute.tensors:
                    yield where, tensor


def _parse(member: str, data: bytes, limits: OnnxLimits) -> ModelProto:
    if len(data) > limits.graph_bytes:
        raise CheckpointTooLarge(f"{member} is {len(data)} bytes, above the limit of {limits.graph_bytes}")
    model = ModelProto()
    try:
        model.ParseFromString(data)  # protobuf only: no external data is loaded, no file is opened
    except Exception as error:  # noqa: BLE001 - protobuf raises DecodeError or RuntimeError variants
        raise MalformedCheckpoint(f"{member} is not an ONNX model: {str(error)[:200]}") from None
    if not model.HasField("graph"):
        raise MalformedCheckpoint(f"{member} holds no graph")
    return model


def _check_operators(member: str, model: ModelProto, limits: OnnxLimits) -> None:
    opsets = {}
    for entry in model.opset_import:
        if entry.domain not in STANDARD_DOMAINS:
            raise CustomOperator(f"{member} imports the custom domain {entry.domain!r:.80}; only the standard ONNX "
                                 "operator set runs here")
        opsets[""] = entry.version
    opset = opsets.get("")
    if opset is None or not MIN_OPSET <= opset <= onnx.defs.onnx_opset_version():
        raise MalformedCheckpoint(f"{member}: the standard opset version {opset} is not in "
                                  f"[{MIN_OPSET}, {onnx.defs.onnx_opset_version()}]")
    if model.functions:
        raise CustomOperator(f"{member} defines local functions ({model.functions[0].name!r:.60}, ...), which are "
                             "custom operators")
    if model.training_info:
        raise CustomOperator(f"{member} carries training info; submit an inference graph")
    nodes = 0
    for graph in _graphs(model.graph):
        for node in graph.node:
            nodes += 1
            if nodes > limits.nodes:
                raise CheckpointTooLarge(f"{member} has more than {limits.nodes} nodes")
            if node.domain not in STANDARD_DOMAINS:
                raise CustomOperator(f"{member}: node {node.name!r:.60} is {node.op_type!r:.60} of the custom "
                                     f"domain {node.domain!r:.80}")
            try:
                onnx.defs.get_schema(node.op_type, opset, "")
            except onnx.defs.SchemaError:
                raise CustomOperator(f"{member}: {node.op_type!r:.60} is not a standard ONNX operator at opset "
                                     f"{opset}") from None


def _check_tensors(member: str, model: ModelProto, limits: OnnxLimits) -> None:
    total = 0
    for graph in _graphs(model.graph):
        if graph.sparse_initializer:
            raise MalformedCheckpoint(f"{member}: sparse initialisers are not accepted; store dense tensors")
        for node in graph.node:
            if any(a.type in (AttributeProto.SPARSE_TENSOR, AttributeProto.SPARSE_TENSORS) for a in node.attribute):
                raise MalformedCheckpoint(f"{member}: node {node.name!r:.60} holds a sparse tensor")
        for where, tensor in _tensors(graph):
            if tensor.data_location == TensorProto.EXTERNAL or len(tensor.external_data):
                location = next((e.value for e in tensor.external_data if e.key == "location"), "?")
                raise ExternalData(f"{member}: {where} keeps its data in the file {location!r:.120}; tensors must "
                                   "be stored inside the graph (no external data, no paths)")
            if tensor.data_type not in NUMERIC_TYPES:
                raise MalformedCheckpoint(f"{member}: {where} is a {_type_name(tensor.data_type)} tensor; only "
                                          "numeric tensors are accepted")
            if any(d < 0 for d in tensor.dims):
                raise MalformedCheckpoint(f"{member}: {where} has a negative dimension")
            numpy_type = NUMERIC_TYPES[tensor.data_type]
            itemsize = 2 if numpy_type is None else np.dtype(numpy_type).itemsize  # None: bfloat16
            nbytes = math.prod(tensor.dims) * itemsize
            if nbytes > limits.initializer_bytes:
                raise CheckpointTooLarge(f"{member}: {where} declares {nbytes} bytes, above the limit of "
                                         f"{limits.initializer_bytes}")
            total += nbytes
            if total > limits.total_initializer_bytes:
                raise CheckpointTooLarge(f"{member}: its tensors exceed {limits.total_initializer_bytes} bytes")
            try:
                array = numpy_helper.to_array(tensor)
            except (ValueError, TypeError) as error:
                raise MalformedCheckpoint(f"{member}: {where}: {str(error)[:200]}") from None
            if array.size != math.prod(tensor.dims):
                raise MalformedCheckpoint(f"{member}: {where} holds {array.size} values for shape {list(tensor.dims)}")
            if tensor.data_type in FLOAT_TYPES and not np.isfinite(array.astype(np.float32, copy=False)).all():
                raise NonFiniteWeights(f"{member}: {where} holds NaN or infinity")


def _declared(member: str, value: onnx.ValueInfoProto) -> tuple[int, tuple[int | str | None, ...]]:
    if not value.type.HasField("tensor_type") or not value.type.tensor_type.HasField("shape"):
        raise SignatureMismatch(f"{member}: {value.name!r:.60} must be a tensor with a declared shape")
    dims: list[int | str | None] = []
    for dim in value.type.tensor_type.shape.dim:
        kind = dim.WhichOneof("value")
        dims.append(dim.dim_value if kind == "dim_value" else dim.dim_param if kind == "dim_param" else None)
    return value.type.tensor_type.elem_type, tuple(dims)


def _check_ports(member: str, kind: str, declared: list[onnx.ValueInfoProto], expected: tuple[Port, ...]) -> None:
    names = [v.name for v in declared]
    if sorted(names) != sorted(p.name for p in expected):
        raise SignatureMismatch(f"{member}: {kind}s are {[n[:40] for n in names[:8]]}; config.json implies "
                                f"{[p.name for p in expected]}")
    by_name = {v.name: v for v in declared}
    for port in expected:
        elem, dims = _declared(member, by_name[port.name])
        if elem != ELEMENT_TYPES[port.dtype]:
            raise SignatureMismatch(f"{member}: {kind} {port.name!r} is {_type_name(elem)}, config.json implies "
                                    f"{port.dtype}")
        shown = ["?" if d is SYMBOLIC else d for d in port.dims]
        if len(dims) != len(port.dims):
            raise SignatureMismatch(f"{member}: {kind} {port.name!r} has rank {len(dims)}, config.json implies "
                                    f"{shown} (? = symbolic)")
        for axis, (have, want) in enumerate(zip(dims, port.dims, strict=True)):
            ok = isinstance(have, str) and have != "" if want is SYMBOLIC else have == want
            if not ok:
                raise SignatureMismatch(f"{member}: {kind} {port.name!r} axis {axis} is {have!r:.40}, config.json "
                                        f"implies {shown} (? = a symbolic dimension such as 'batch')")


def check_graph(member: str, data: bytes, config: OnnxConfig, limits: OnnxLimits = DEFAULT_LIMITS) -> None:
    """Refuse graph MEMBER (its bytes DATA) unless it is safe data with the signature CONFIG implies."""
    model = _parse(member, data, limits)
    _check_operators(member, model, limits)
    _check_tensors(member, model, limits)
    stored = {t.name for t in model.graph.initializer}
    inputs, outputs = signature(member, config)
    _check_ports(member, "input", [v for v in model.graph.input if v.name not in stored], inputs)
    _check_ports(member, "output", list(model.graph.output), outputs)
    try:
        onnx.checker.check_model(model)
    except (onnx.checker.ValidationError, onnx.defs.SchemaError) as error:
        raise MalformedCheckpoint(f"{member} fails the ONNX checker: {str(error)[:300]}") from None
