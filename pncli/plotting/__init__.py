"""Figures in the paper's style, made from records only."""
