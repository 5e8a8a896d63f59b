# PitWatch API / worker image. Build: docker build -t pitwatch .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    PITWATCH_DATA_DIR=/data PITWATCH_HOST=0.0.0.0 PITWATCH_PORT=8000

WORKDIR /app
# rasterio, opencv-python-headless, shapely and pyproj ship manylinux wheels with their
# native libraries, so no system GDAL is needed.
COPY pyproject.toml README.md alembic.ini ./
COPY app ./app
COPY migrations ./migrations
COPY static ./static
# editable: app/ stays next to static/ and migrations/, which it finds relative to itself
RUN pip install --no-cache-dir -e . \
 && useradd --system --uid 10001 pitwatch \
 && mkdir -p /data && chown pitwatch /data

USER pitwatch
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s \
  CMD python -c "import urllib.request,sys; urllib.request.urlopen('http://127.0.0.1:8000/api/v1/health'); sys.exit(0)"
CMD ["pitwatch", "serve"]
