# busride image: the whole system (edge/fleet, ingest, pipeline, map) as one installable package.
# Build: docker build -t busride .   (see docs/deploy.md)
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml constraints.txt README.md ./
COPY busride ./busride
COPY edge ./edge
COPY ingest ./ingest
COPY pipeline ./pipeline
COPY storage ./storage
RUN pip install --no-cache-dir -c constraints.txt .
# Archive, segment store, state and map outputs live on volumes.
VOLUME ["/data"]
ENTRYPOINT ["busride"]
CMD ["--help"]
