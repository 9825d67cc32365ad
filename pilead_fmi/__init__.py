"""pilead-fmi: model-free PI-Lead tuning by the ultimate sensitivity principle, on FMUs."""

__version__ = "0.1.0"
