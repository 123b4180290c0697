"""The synthetic world: a procedural scene that renders at any pose (``world``), scripted
motions through it (``motion``), recording writers (``bagwrite``) and the synthetic corpus
builder (``synth``, ``gemnav-data synth``)."""
