"""The four-variant ablation: experiments, parallel runs, result tables."""
