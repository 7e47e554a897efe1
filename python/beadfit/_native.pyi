"""Type stubs of the native module (Rust, PyO3); the package's functions wrap these."""

from typing import Any, Callable, Dict, List, Optional, Tuple

def version() -> str: ...
def simulate(path: Optional[str] = None, json: Optional[str] = None) -> Dict[str, Any]: ...
def observe(
    files: List[str],
    tables: List[Tuple[str, str]],
    setup_path: Optional[str] = None,
    setup_json: Optional[str] = None,
    same_strike: bool = False,
    out: Optional[str] = None,
    at: Optional[str] = None,
) -> str: ...
def fit(study: str, out: Optional[str] = None) -> str: ...
def sample(
    study: str,
    out: str,
    resume: bool = False,
    progress: Optional[Callable[[int, int, float, int], None]] = None,
) -> str: ...
def calibrate(
    campaign: str,
    out: str,
    dry_run: bool = False,
    progress: Optional[Callable[[int, int, float, int], None]] = None,
    log: Optional[Callable[[str], None]] = None,
) -> str: ...
def restitution(
    alpha: Optional[float] = None, e: Optional[float] = None, clip_tensile: bool = False
) -> Tuple[float, float]: ...
