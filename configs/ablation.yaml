# The ablation of the adaptive law (arnac_torch/pipeline/ablation.py): the paper's experiment
# (configs/paper.yaml: scenario, gains, seeds and pretraining unchanged) with every step of the
# ablation deployed besides the paper's controllers. Every step is eq. 20 at ARNAC's gains
# (Λ = diag(10, 5), K = diag(55, 40)) with terms switched off:
#   linear       τ = Kδ                      (no network, k_σ = k_u = 0)
#   robust       τ = Kδ + (k_σ + k_u) sgn δ
#   pd_matched   PD with K_p = KΛ = diag(550, 200), K_d = K = diag(55, 40)  (= linear)
#   nnbc_frozen  the nnbc networks, never adapted (X = 0)
#   arnac_frozen the ACROA networks, never adapted;  grad_frozen likewise for grad
# results.md gets an "Ablation" section and figures/ablation.png.
extends: paper.yaml
name: ablation

baselines:
  controllers: [ctc, pd, pd_matched, linear, robust, nnbc, nnbc_frozen, arnac_frozen, grad_frozen]
