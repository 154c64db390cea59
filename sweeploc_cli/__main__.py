from sweeploc_cli.cli.main import main

main()
