# rspu roadside unit. Build: docker build -t rspu .
# Run:  docker run --rm --network host -v /etc/rspu:/etc/rspu:ro -v rspu-state:/var/lib/rspu rspu
# (host networking: Zenoh peers and the camera are on the intersection LAN)
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
# libgl/libglib are not needed by opencv-python-headless; ffmpeg is inside the OpenCV wheel
RUN useradd --system --home /var/lib/rspu --create-home rspu
WORKDIR /src
COPY pyproject.toml README.md ./
COPY rspu ./rspu
RUN pip install . && rm -rf /src
COPY configs/site.example.toml /etc/rspu/site.toml

USER rspu
WORKDIR /var/lib/rspu
EXPOSE 9108 7447
STOPSIGNAL SIGTERM
HEALTHCHECK --interval=30s --timeout=5s CMD python -c "import urllib.request,sys; urllib.request.urlopen('http://127.0.0.1:9108/metrics', timeout=3)" || exit 1
ENTRYPOINT ["rspu"]
VOLUME ["/var/lib/rspu"]
CMD ["run", "--config", "/etc/rspu/site.toml", "--state", "/var/lib/rspu"]
