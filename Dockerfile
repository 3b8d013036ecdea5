# The same recipe as the README: scripts/setup-venv creates .venv and installs epimech.
FROM python:3.12-slim-bookworm
# make for the README commands; X/GL libraries the gmsh wheel links against
RUN apt-get update && apt-get install -y --no-install-recommends \
        make libglu1-mesa libxrender1 libxcursor1 libxft2 libxinerama1 \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/epimech
COPY . .
RUN ./scripts/setup-venv
ENV PATH=/opt/epimech/.venv/bin:$PATH \
    OMP_NUM_THREADS=1
CMD ["make", "run"]
