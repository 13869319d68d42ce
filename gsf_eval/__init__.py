"""gsf_eval: BEV AP by distance, mean depth error, reports and comparisons (docs/evaluation.md).

Entry points: `gsf_eval.evaluate.evaluate_run` / `evaluate`, `gsf_eval.report.report_run`,
`gsf_eval.compare.compare_runs`, and the `gsf-eval` command (`gsf_eval.cli`). No torch.
"""
