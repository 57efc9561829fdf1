# cadpose: API and workers in one image (the command picks the role).
# CUDA-capable torch comes from PyPI's default wheels; workers use the GPU when one is visible.
FROM python:3.11-slim

# EGL/Mesa for headless pyrender, libgl for OpenCV, libheif via pillow-heif's wheels
RUN apt-get update && apt-get install -y --no-install-recommends \
        libegl1 libgl1 libgles2 libosmesa6 libglib2.0-0 libgomp1 \
    && rm -rf /var/lib/apt/lists/*

ENV PYOPENGL_PLATFORM=egl \
    CADPOSE_DATA_DIR=/data \
    PYTHONUNBUFFERED=1

WORKDIR /app
COPY pyproject.toml README.md ./
COPY app ./app
COPY workers ./workers
COPY cad_store ./cad_store
RUN pip install --no-cache-dir .

VOLUME /data
EXPOSE 8000
CMD ["cadpose", "serve", "--host", "0.0.0.0", "--port", "8000"]
