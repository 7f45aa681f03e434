# One image for every quadscout process; docker-compose.yml picks the command.
FROM python:3.11-slim
WORKDIR /quadscout
COPY pyproject.toml README.md ./
COPY common common
COPY services services
COPY quadscout quadscout
COPY configs configs
COPY maps maps
RUN pip install --no-cache-dir .
ENV PYTHONUNBUFFERED=1
CMD ["quadscout", "--help"]
