"""Robust LMPC for uncertain linear systems (Chapters 6-8)."""
