# The two commands a user needs: `make train` and `make test`. Both install what is missing first.
BUILD ?= build
CONFIG ?= deploy/configs/paper.pbtxt
RUN ?= runs/paper
JOBS ?= $(shell nproc)

.PHONY: deps build test bench train clean

deps:
	@bash deploy/install-deps.sh

build: deps
	@cmake -S . -B $(BUILD) -DCMAKE_BUILD_TYPE=Release >/dev/null
	@cmake --build $(BUILD) -j $(JOBS)

test: build
	ctest --test-dir $(BUILD) --output-on-failure -j $(JOBS)

bench: build
	$(BUILD)/zerog-bench --benchmark_repetitions=5 --benchmark_report_aggregates_only=true

train: build
	$(BUILD)/zerog train --config $(CONFIG) --out $(RUN) --workers $(JOBS)

clean:
	rm -rf $(BUILD)
