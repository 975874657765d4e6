"""hawkeye: a badminton Hawk-Eye for two ordinary cameras, on a CPU.

``hawkeye.process_match(path)`` does what ``hawkeye process`` does (see
:func:`hawkeye.pipeline.process_match`); the stages are the modules ``court``,
``calibration``, ``video``, ``detection``, ``stereo``, ``tracking``, ``fitting``,
``line_calls``, ``report``, ``pipeline``, ``simulate``.
"""

__version__ = "0.1.0"

__all__ = ["process_match", "PipelineConfig"]


def __getattr__(name: str):
    # imported on first use: ``import hawkeye`` stays light (no OpenCV or numba yet)
    if name in __all__:
        from hawkeye import pipeline

        return getattr(pipeline, name)
    raise AttributeError(f"module 'hawkeye' has no attribute {name!r}")
