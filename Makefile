# Two commands: `make demo` and `make test`. Everything else is set up by them.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test lint bench clean ros chromium

$(BIN)/python:
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found (cosurg needs Python >= 3.11); set PYTHON=..." >&2; exit 2; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# The core and the live page (viser), so that `cosurg live --device simulated` runs after `make demo`.
$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[live]'
	@touch $@

$(VENV)/.installed-dev: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $@ $(VENV)/.installed

demo: $(VENV)/.installed
	$(BIN)/cosurg study --participants 5 --out runs/study --resume --sweep sweeps/results/paper_gaps

# ROS 1 from Debian (apt, as root), reached from the venv through a .pth file that
# appends Debian's dist-packages (the venv's own packages win); crtk_msgs generated with
# Debian's genpy into the venv; ROS 2 (PyPI wheels) in its own venv, .venv/ros2, since its
# message packages share ROS 1's names. Idempotent: seconds when all is there.
ROS_APT := python3-rospy python3-rosmaster python3-geometry-msgs python3-sensor-msgs \
	python3-std-msgs python3-genpy python3-genmsg ros-std-msgs ros-geometry-msgs \
	ros-sensor-msgs python3-pykdl python3-numpy iproute2 util-linux

ros: $(VENV)/.installed $(VENV)/ros2/.installed
	@dpkg -s $(ROS_APT) >/dev/null 2>&1 || { apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $(ROS_APT); }
	@echo /usr/lib/python3/dist-packages > "$$($(BIN)/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')/zz_debian_ros1.pth"
	@$(BIN)/python -c 'import crtk_msgs.msg, crtk_msgs.srv' 2>/dev/null || $(BIN)/python -m cosurg.robot.crtk.msggen

$(VENV)/ros2/.installed: pyproject.toml | $(BIN)/python
	$(PYTHON) -m venv $(VENV)/ros2
	$(VENV)/ros2/bin/python -m pip install --quiet -e '.[ros2]'
	@touch $@

# Debian's Chromium for the browser tests (playwright drives it; never `playwright install`).
chromium:
	@test -x /usr/bin/chromium || { apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium; }

# The real-time tests (30 ms rules, browser screenshots, ROS round trips) run last, alone; a
# failure is retried twice (pytest-rerunfailures prints every rerun as R), since one host stall
# on a shared 2-core VM can break a 30 ms deadline.
test: $(VENV)/.installed-dev ros chromium
	$(BIN)/ruff check src tests benchmarks examples scripts
	$(BIN)/ruff format --check src tests benchmarks examples scripts
	$(BIN)/mypy
	$(BIN)/python -m pytest -n 2 -q -m 'not realtime'
	$(BIN)/python -m pytest -q -m realtime --reruns 2 --reruns-delay 2

bench: $(VENV)/.installed-dev
	for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
