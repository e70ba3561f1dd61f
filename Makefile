# The two commands a user needs: `make train` and `make test`. Both install what is missing first.
BUILD ?= build
CONFIG ?= deploy/configs/lab-floor.pbtxt
RUN ?= runs/lab-floor
JOBS ?= $(shell nproc)

.PHONY: deps build test bench train clean fuzz fuzz-deps test-sanitize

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

# make fuzz: the libFuzzer targets of tests/fuzz (clang, ASan, UBSan) in their own build folder, each run for
# FUZZ_SECONDS on its seeds; one line per target (executions, crashes), exit 1 on a crash. FUZZ_TARGETS picks some;
# FUZZ_RUNS=N stops each after N executions.
FUZZ_BUILD ?= build-fuzz
FUZZ_SECONDS ?= 30
FUZZ_TARGETS ?=
FUZZ_RUNS ?=

fuzz-deps:
	@bash deploy/install-deps.sh fuzz

fuzz: fuzz-deps
	@CC=clang CXX=clang++ cmake -S . -B $(FUZZ_BUILD) -DCMAKE_BUILD_TYPE=RelWithDebInfo -DZEROG_FUZZ=ON >/dev/null
	@cmake --build $(FUZZ_BUILD) -j $(JOBS) --target zerog-fuzz
	@FUZZ_RUNS=$(FUZZ_RUNS) bash tests/fuzz/run.sh $(FUZZ_BUILD) $(FUZZ_SECONDS) $(FUZZ_TARGETS)

# make test-sanitize: the whole suite built with AddressSanitizer and UndefinedBehaviorSanitizer in its own build
# folder; any report fails the test (child processes are sanitized too). The HIL tests' trained policies are taken
# from $(BUILD)'s test cache when make test left them there (training under ASan would take far longer).
# SANITIZE_CTEST_ARGS passes on to ctest (e.g. -R Config).
SANITIZE_BUILD ?= build-sanitize
SANITIZE_CTEST_ARGS ?=
SANITIZE_ENV = ASAN_OPTIONS=detect_leaks=1 \
  UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
  LSAN_OPTIONS=suppressions=$(CURDIR)/tests/sanitize/lsan.supp:print_suppressions=0

# -O1, as the sanitizers' documentation advises; GCC 12.2 at -O2 also miscompiles a bit-counting loop of the tests
# (tests/sanitize/gcc12_vrp_repro.cpp), which -O1 does not.
test-sanitize: deps
	@cmake -S . -B $(SANITIZE_BUILD) -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O1 -g -DNDEBUG" \
	  -DCMAKE_C_FLAGS_RELWITHDEBINFO="-O1 -g -DNDEBUG" -DZEROG_SANITIZE=ON >/dev/null
	@$(SANITIZE_ENV) cmake --build $(SANITIZE_BUILD) -j $(JOBS) --target zerog-tests
	@for dir in $(BUILD)/test-cache/hil-*; do run=$$(basename $$dir); \
	  if [ -f $$dir/policy.pb ] && [ ! -f $(SANITIZE_BUILD)/test-cache/$$run/policy.pb ]; then \
	    mkdir -p $(SANITIZE_BUILD)/test-cache/$$run && cp $$dir/policy.pb $(SANITIZE_BUILD)/test-cache/$$run/; fi; done
	$(SANITIZE_ENV) ctest --test-dir $(SANITIZE_BUILD) --output-on-failure -j $(JOBS) $(SANITIZE_CTEST_ARGS)

clean:
	rm -rf $(BUILD) $(FUZZ_BUILD) $(SANITIZE_BUILD)
