"""Generative replay: t-DGR and DGR (:mod:`callbacks.replay.tdgr`, the thesis' Algorithm 1) and CRIL
(:mod:`callbacks.replay.cril`), with the replay budget, chunked generation, the replay-quality probe, the artifact
folder and CRIL's dynamics training in modules of their own."""
