# The image for Ray nodes that run aesweep sweeps (head and workers alike).
FROM rayproject/ray:2.60.0-py311-cpu
WORKDIR /home/ray/aesweep
COPY --chown=ray:users pyproject.toml README.md ./
COPY --chown=ray:users aesweep ./aesweep
COPY --chown=ray:users search_spaces ./search_spaces
COPY --chown=ray:users configs ./configs
# The CPU build of torch first, so the project's range is already met (no CUDA download).
RUN pip install --no-cache-dir --index-url https://download.pytorch.org/whl/cpu torch==2.13.0 \
 && pip install --no-cache-dir -e '.[envpool]'   # EnvPool: for scenario.backend: envpool
