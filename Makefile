# The README's two commands: `make demo` and `make test`. Each one sets up .venv first.
PY      ?= python3
VENV    := .venv
VPY     := $(VENV)/bin/python
STAMP   := $(VENV)/.installed
# Debian packages the project needs at run or test time (installed only when missing).
APT_PKGS := libportaudio2 chromium g++ gcc-avr avr-libc arduino-core-avr espeak-ng slurmctld slurmd slurm-client munge

.PHONY: demo test setup apt clean

setup: $(STAMP)

apt:
	@missing=""; for p in $(APT_PKGS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing" >&2; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing >/dev/null; \
	fi

$(STAMP): pyproject.toml | apt
	@test -x $(VPY) || $(PY) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip
	$(VPY) -m pip install -q -e '.[dev,mic,cluster]'
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/hopperlab demo --out demo_out

test: $(STAMP)
	$(VPY) -m pytest -q -n 2 --dist loadgroup --no-loadscope-reorder

clean:
	rm -rf $(VENV) demo_out
