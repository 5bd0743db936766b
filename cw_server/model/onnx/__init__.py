"""Any world model, as data: `contactworld-onnx/1` checkpoints planned on the server (issue 14).

A submission of this kind is a plain tar of `config.json` and standard-operator ONNX graphs
(`format`: the archive and its config; `validate`: the graph checks that run before any
onnxruntime session exists; `runtime`: bounded sessions and the planning-model adapter the
unchanged CEM plans with; `export`: the reference family written in this format). Nothing
here imports onnx or onnxruntime at package import, so the server's socket loop stays light.
"""
