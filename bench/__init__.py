"""Benchmarks: each `bench_*.py` module here has ``run(quick: bool) -> list[Figure]`` and
prints nothing itself; `python -m bench` (make bench) runs them all, prints the figures and
the machine they were measured on. Benchmarks never fail on timing."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Figure:
    name: str
    value: float
    unit: str
    target: str = ""

    def line(self) -> str:
        target = f"  (target {self.target})" if self.target else ""
        whole = float(self.value).is_integer() and abs(self.value) < 1e12  # a count: every digit
        return f"  {self.name:<58} {self.value:>12.0f} {self.unit}{target}" if whole else \
            f"  {self.name:<58} {self.value:>12.4g} {self.unit}{target}"
