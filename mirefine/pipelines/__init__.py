"""Drivers of whole workflows over the stages below: a BOP scene refined group by group, the demo,
autolabeling."""
