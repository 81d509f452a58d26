# AttentionTuner: imitation loss + lam * BCE(captured head, E), lam 10 on head 1 of layer 1 (thesis chapter 3).
tuner:
  lam: 10.0
